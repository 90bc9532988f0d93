"""The foundation layer: what every other package may import.

``errors`` (the exception hierarchy), ``atomic`` (write-then-rename files),
``yaml_file`` and ``json_file`` (strict readers and atomic writers), ``seeds`` (the seed range) and
``interrupts`` (Ctrl-C: the command line's handler and the long loops' ``check()``). These modules
import nothing from the project. ``transforms``, ``calib``, ``perception`` and
``policy`` import nothing from ``s2r`` except this package and the recording
format (:mod:`s2r.recording`); ``tests/test_layers.py`` checks the rule.
"""
