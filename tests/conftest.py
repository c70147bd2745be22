import os

# pymavlink speaks MAVLink 1 unless told otherwise before import; PX4 speaks 2.
os.environ.setdefault("MAVLINK20", "1")
