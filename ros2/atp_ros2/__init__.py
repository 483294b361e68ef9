"""atp_ros2: a ros2_control arm as an atp arm over rmw_zenoh's wire, with no ROS installed.

The layers, lowest first (docs/ros2.md):
- `interfaces`: the ROS 2 interface definitions atp speaks (.msg / .srv / .action text, Jazzy).
- `idl`: those definitions parsed into message types, services and actions derived as rosidl does.
- `typehash`: REP 2011 type descriptions and their RIHS01 hashes.
- `cdr`: CDR (XCDR1, little-endian) encoding and decoding of messages as plain dicts.
- `keys`: rmw_zenoh's key expressions, liveliness tokens, QoS strings and sample attachments, and the
  key layout of zenoh-bridge-ros2dds.
- `node`: a ROS 2 node on a zenoh session (publishers, subscriptions, service clients, tokens).
- `arm`, `report`: the arm: joint states in, checked trajectories out, execution reports.
- `service`: the atp side, `<prefix>/arm/<name>/{execute,state,stop}`; `cli`: `atp-ros2`.
"""
