"""Pipeline: frames in, object-pose posteriors out (forward reasoning over a frame's features)."""
