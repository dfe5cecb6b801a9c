"""Evaluation of pose estimates: BOP metrics, uncertainty scores (NLL, HDR coverage), baselines.

Modules: :mod:`.metrics` (rotation/translation error, ADD, ADD-S, MSSD, MSPD, recalls),
:mod:`.uncertainty` (NLL, highest-density-region coverage, calibration curve), :mod:`.baselines`
(OpenCV PnP-RANSAC + LM, 3-D/3-D RANSAC + Open3D ICP on the same matches) and :mod:`.report`
(``mpgpose evaluate``: per-frame rows, summaries, JSON/CSV, CI thresholds). See docs/evaluation.md.
"""
