"""Physics of the robot: geometry and kinematics, cable statics, the batched Newton
forward kinematics, tension distribution.
"""
