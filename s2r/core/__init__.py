"""The foundation layer: what every other package may import.

``errors`` (the exception hierarchy), ``atomic`` (write-then-rename files),
``yaml_file`` and ``json_file`` (strict readers and atomic writers). These modules
import nothing from the project. ``transforms``, ``calib``, ``perception`` and
``policy`` import nothing from ``s2r`` except this package and the recording
format (:mod:`s2r.recording`); ``tests/test_layers.py`` checks the rule.
"""
