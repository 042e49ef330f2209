"""ROS 2 robots over Zenoh, no ROS install: rmw_zenoh's keys, attachments, liveliness tokens and
CDR messages (keys, attachment, messages), one ROS 2 node on a Zenoh session (node), the agent's
link to a robot and the RobotBody over it (robot_link), a robot as an agent's external body —
DriveBody out, PoseMeasured in (agent_body), frames between a robot's map and the mesh (frames),
and a stand-in robot process for tests and demos (standin_robot). docs/robots.md."""
