"""The clutch rig on a CAN bus: the rig's DBC (``dbc/clutch_rig.dbc``), the bridge node between
the rig's topics and a bench's frames, the rig emulator behind the same DBC, and export and
import of runs as MDF4 and Vector CAN logs."""
