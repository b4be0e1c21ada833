"""vinejax.geometry: the JAX grasp core (centre of mass, grasp candidates, scoring, 2D->3D).

Public API::

    from vinejax.geometry import GripperParams, plan_grasp, TrussBatch, pack_features, plan_batch
    from vinejax.geometry import plan_winners      # winners only, for many trusses
    from vinejax.geometry.lift import lift_grasp, GraspPose, roll_for_closing_angle
"""

from vinejax.geometry.batch import TrussBatch, pack_features, pack_json, unpack_features
from vinejax.geometry.candidates import REASONS, GraspBatch, score_candidates
from vinejax.geometry.com import center_of_mass
from vinejax.geometry.gripper import GripperParams
from vinejax.geometry.plan import grasp_from_batch, plan_batch, plan_grasp
from vinejax.geometry.winners import GraspWinners, plan_winners

__all__ = ["GripperParams", "TrussBatch", "GraspBatch", "REASONS", "pack_features", "pack_json",
           "unpack_features", "plan_batch", "plan_grasp", "grasp_from_batch", "score_candidates",
           "center_of_mass", "GraspWinners", "plan_winners"]
