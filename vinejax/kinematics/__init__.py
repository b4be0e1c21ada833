"""vinejax.kinematics: URDF → JAX kinematic tree, batched FK and Jacobians, IK by optimisation.

    from vinejax.kinematics import load_robot, solve_ik
    robot = load_robot()                            # the PincherX 150
    chain = robot.chain("px150/ee_gripper_link")    # waist, shoulder, elbow, wrist_angle, wrist_rotate
    T = chain.fk(q)                                 # (..., 5) -> (..., 4, 4)
"""

from vinejax.kinematics.ik import IKResult, solve_ik, solve_ik_pose, tool_rotation
from vinejax.kinematics.robot import Chain, Robot, load_robot, robot_from_urdf_string
from vinejax.kinematics.track import track_ik

__all__ = ["Chain", "IKResult", "Robot", "load_robot", "robot_from_urdf_string", "solve_ik",
           "solve_ik_pose", "tool_rotation", "track_ik"]
