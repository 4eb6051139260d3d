"""The paper's control law in pure numpy: no I/O, no clock, no asyncio.

Axes: the law works in the paper's axes (x north, y east, z up), reached from MAVLink's NED by
:func:`coordinator.law.frames.ned_to_paper`, the one conversion in formup.
"""
