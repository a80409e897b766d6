"""What composes recording, replay and evaluation into one command: ``reproduce``, ``study``
(the closed-loop crossover), ``sweep`` and ``replay`` (predictions written as a recording).
The one part of ``analysis`` that may import ``capture``."""
