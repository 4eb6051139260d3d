"""Flight records: the bus recording (MCAP), its replay, the run directory and the report.

The tlogs (raw MAVLink) are written by :mod:`coordinator.link.tlog`.
"""
