"""Vision: marker maps, camera models, capture backends and the ArUco-map pose estimator.

frame (capture.py) -> markers -> one PnP over the map (estimator.py) -> pose in the map frame and NED
"""
