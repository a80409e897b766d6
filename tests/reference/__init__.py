"""The slow, obviously right implementations the compiled code is held to: ``dense`` (the
learner, Algorithm 1 with dense vectors), ``emg``, ``frame`` and ``servo`` (the simulation
kernels). Imported by the tests as ``reference.<name>`` (this folder's parent is on the path,
see ``tests/conftest.py``) and by ``benchmarks/learner.py`` by its path."""
