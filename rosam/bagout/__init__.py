"""Estimates as a ROS 2 bag (MCAP or sqlite3), written by rosbags: no ROS install needed.

``messages`` builds the ROS messages from rosam's arrays; ``writer`` streams them into a bag
during the run and puts the file in place when it ends.
"""
