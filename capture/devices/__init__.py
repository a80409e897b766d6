"""The rig's devices: the interfaces every device implements (``interfaces``), the AX-12
servo bus and its emulator on a pty, the EMG sources (NI-DAQmx, Lab Streaming Layer, files)
and the rig check."""
