"""A toy method, one folder laid out as vggtdp/methods/<name>/ is: a method nobody would ship, which sees
only the gripper opening and the arm's proprioception."""
