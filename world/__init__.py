"""The simulated city: map, robots, sensors (odometry, magnetometer, camera) and the communication
graph.

Only the world (and the recorder) see ground truth; robots get observations.
"""
