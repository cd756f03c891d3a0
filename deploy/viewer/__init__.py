"""The Foxglove view of a run: well-known schemas for the recording and the live WebSocket server.

- ``colours``: one colour per robot (figures and the 3D scene use the same).
- ``scene``: a run's steps as Foxglove messages (protobuf, from foxglove-sdk): the city, the frame
  tree ``map -> robot_<i>``, estimates, covariance ellipses, the communication graph, particles,
  camera images and a log of link events and status changes.
- ``live``: ``--live [PORT]``, foxglove-sdk's WebSocket server on 127.0.0.1.
- ``layout``: the Foxglove layout (deploy/foxglove/swarm_layout.json).
"""
