"""Real hardware: the PincherX 150 over dynamixel-sdk (Protocol 2.0, the XL430 control table, the goal
guard) and the RealSense camera over pyrealsense2."""
