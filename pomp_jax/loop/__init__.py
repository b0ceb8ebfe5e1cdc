"""The POMP closed loop (paper sec. 3, Fig. 2a): kinematic module -> target pose -> simulator -> phase of the
simulated pose -> next motion variables, for any skeleton, one frame per ``pomp_step``.

One frame i (``pomp_step(models, state, controls_t) -> (state, outputs)``); the state holds frame i-1:

1. **Root frame estimate** of i: the root frame of i-1 advanced by d_{i-1} (constant velocity); x_i's
   trajectory window is expressed in it.
2. **x_i** in ``MotionLayout`` order, as ``kinematic.data.clip_pairs`` builds training pairs: p_{i-1}, d_{i-1},
   q_{i-1}, qdot_{i-1} (fed-back pose in the root frame of i-1), the trajectory window (past samples from a ring
   buffer of root frames, the centre, future samples blended from the previous prediction and the controls,
   ``controls.blend_trajectory``), terrain heights (``sim.terrain.terrain_features`` on 3 lines, relative to the
   ground under the character), contact impulses j_i of the last step, gait and style one-hots. Normalised with
   the checkpoint's statistics, clipped to +-``input_clip`` standard deviations when set.
3. **Kinematic module** (``kinematic_apply``: DDIM steps, a fresh key per frame); y_i denormalised.
4. **Target pose**: 6D rotations -> quaternions; the root joint's rotation is relative to the root frame of i
   (the frame of i-1 advanced by the predicted d_i); joints above the root are identity.
5. **Simulation** (``use_dynamics``): the simulator boundary (``sim.faults.guarded_step`` around the MJX step,
   outputs behind ``stop_gradient``; a failed step is reset and flagged) steps toward the target conditioned as
   in ``LoopConfig`` (start ramp, lift out of the terrain, root velocity tracking, substep interpolation, push
   schedule). Without dynamics the fed-back pose is the target and the impulses are zero.
6. **Root frame of i** for the fed-back pose: ``anchor="kinematic"`` (default) the frame of step 4;
   ``"simulated"`` re-derived from the fed-back pose as ``features.motion_features`` defines it (unsmoothed);
   ``"tracked"`` the frame of step 4 moved by ``anchor_gain`` times the body's offset from its target. Joint
   positions and velocities (backward difference times fps) in that frame.
7. **Phase** (``use_phase_module``): the aligned-PAE inference window (paper sec. 3.4; ``phase.window``): the
   last H + 1 simulated velocities, K artificial frames from the residual, and H - K target frames decoded by the
   PAE from the predicted phase (``future_targets="decode"``) or the current target held (``"hold"``);
   normalised with the PAE statistics (static columns exactly 0, ``mask_static_window``); ``phase_variables``
   gives p_i, optionally through the phase-locked filter (``phase_smoothing``, ``smooth_phase``) and blended
   toward the predicted phase (``phase_blend``). Without the module p_i is the kinematic module's own predicted
   phase (``phase_from_prediction``).
8. **Next state**: d_i, the fed-back pose in its root frame, the predicted future trajectory in world
   coordinates, the root frame pushed into the history ring buffer, the impulses.

Modules: ``types`` (``LoopConfig``, ``LoopModels``, ``LoopState``, ``StepOutputs``), ``build`` (``make_models``,
``load_models``), ``geometry`` (root-frame maths), ``phase`` (steps 7's helpers), ``step`` (the stages, the
frame, the scans). ``rollout`` is ``lax.scan`` of ``pomp_step``; ``batch_rollout`` vmaps it over characters;
``rollout_jit`` / ``batch_rollout_jit`` are the jitted edges. ``realtime.HostLoop`` runs the same two stages
(``kinematic_stage``, ``feedback_stage``) around C MuJoCo.
"""


from pomp_jax.loop.build import (KINEMATIC_PHASES, default_pairs, load_models, make_models, mask_static_inputs,
                                 mask_static_window, mask_untrained_inputs, rest_pose, runs_phase_module)
from pomp_jax.loop.geometry import (advance_root, facing_yaw, heading, ring_ordered, ring_write, rotate_xz, rotate_y,
                                    world_positions, wrap_angle)
from pomp_jax.loop.phase import future_targets, phase_from_params, phase_from_prediction, smooth_phase
from pomp_jax.loop.step import (KinematicStage, assemble_x, batch_init, batch_rollout, batch_rollout_jit,
                                condition_inputs, feedback_stage, ground_under, init_state, initial_pose,
                                kinematic_stage, next_state, pomp_step, ramp_target, root_frame_motion,
                                rollout, rollout_jit, target_pose, trajectory_window)
from pomp_jax.loop.types import LoopConfig, LoopModels, LoopState, StepOutputs

__all__ = ["LoopConfig", "LoopModels", "LoopState", "StepOutputs", "make_models", "load_models", "init_state",
           "KINEMATIC_PHASES", "runs_phase_module",
           "batch_init", "pomp_step", "ramp_target", "mask_static_inputs", "mask_static_window", "KinematicStage",
           "kinematic_stage", "feedback_stage", "ground_under", "root_frame_motion", "next_state", "initial_pose",
           "rollout",
           "batch_rollout", "rollout_jit", "condition_inputs",
           "batch_rollout_jit", "assemble_x", "target_pose", "trajectory_window", "advance_root", "facing_yaw",
           "default_pairs", "mask_untrained_inputs", "rest_pose", "world_positions", "rotate_xz", "rotate_y", "heading", "wrap_angle",
           "ring_write", "ring_ordered", "phase_from_prediction", "phase_from_params", "smooth_phase",
           "future_targets"]
