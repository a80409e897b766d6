"""The simulated world: four AX-12 servos, the box-and-blocks task, a user and their EMG.

Apart from the devices, the control loop and the recorder: the loop drives these through the
same device interfaces as the real rig (``world.SimServoBus``, ``world.SimEmgSource``,
``world.SimForceSensor``), so it cannot tell them apart.
"""
