"""Unit conversions shared by every layer.

mpgpose computes in metres; BOP files (poses, meshes, depth scales) and reports use millimetres.
"""

#: Millimetres per metre: ``x_mm = MM * x_m``.
MM = 1000.0
