"""tandem-mavlink: the vehicle on standard MAVLink over UDP (QGroundControl, MAVProxy, MAVSDK)."""
