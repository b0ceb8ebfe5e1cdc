"""The POMP closed loop (paper section 3, Fig. 2a): kinematic module -> target pose -> PD + MJX step ->
phase of the simulated pose -> next motion variables, for any skeleton, one frame per ``pomp_step``.

One frame i (``pomp_step(models, state, controls_t) -> (state, outputs)``), with the state holding the
quantities of frame i-1:

1. **Root frame estimate** of frame i: the root frame of i-1 advanced by d_{i-1} (constant velocity). The
   trajectory window of x_i is expressed in it (training pairs hold frame i's window in frame i's root frame,
   which the loop cannot know before it predicts d_i; the difference is one frame of root acceleration).
2. **x_i** in ``MotionLayout`` order, assembled exactly as ``kinematic.data.clip_pairs`` does:
   p_{i-1} (phase of the simulated pose of i-1), d_{i-1}, q_{i-1}, qdot_{i-1} (fed-back pose of i-1 in the
   root frame of i-1), trajectory window of frame i (past samples from a ring buffer of past root frames,
   the centre, and the future samples blended from the previous prediction and the user's controls,
   ``controls.blend_trajectory``), terrain heights (``sim.terrain.terrain_features`` on 3 lines, minus the
   ground height under the character; zeros on flat ground and without a terrain), contact impulses of the
   last simulation step (the paper's j_{i}, produced by the step of frame i-1), gait and style one-hots
   from the controls. Normalised with the checkpoint's x statistics (then clipped to +-``input_clip``
   standard deviations when set).
3. **Kinematic module** (``kinematic_apply``, cfg.sample_steps DDIM steps, a fresh key per frame split
   from ``state.key``); y_i denormalised.
4. **Target pose**: 6D rotations -> quaternions (``rotations.sixd_to_quat``); the root joint's rotation is
   relative to the root frame (as in ``features.motion_features``), so its world rotation is
   yaw_to_quat(yaw_i) * q_root; joints above the root are identity; the root frame of i is the root frame
   of i-1 advanced by the predicted d_i = (v_x, v_z, yaw rate) in the frame of i-1; the root joint sits at
   the predicted root-frame position q_i[root] of that frame.
5. **Simulation** (``use_dynamics``): ``sim.faults.guarded_step`` (PD + MJX substeps, outputs behind
   ``stop_gradient``; a failed step is reset and flagged). Without dynamics the target pose is the
   fed-back pose and the impulses are zero. The simulator's set point is the target pose conditioned as
   ``realtime.HostLoop`` conditions it for C MuJoCo (all on by default): for the first ``ramp_seconds`` it
   is blended in from the simulated pose (weight (frame + 1) / (ramp frames + 1); root linearly, rotations
   by slerp), it is lifted out of the terrain (``lift_targets``; the characters also start with their lowest
   collider ``sim.clearance.GROUND_CLEARANCE`` above it), and the root residual damps toward its horizontal
   and rotational velocity (``track_velocity="root"``; finite difference of consecutive set points, the
   previous one held in ``SimState.prev_target``), and inside the frame the set point moves from the previous
   target to this one over the substeps (``interpolate_targets``). Around a push the residual root limits
   follow the push schedule (``push_residual_scale``, ``push_recover_s``). ``StepOutputs.target`` stays the
   kinematic module's pose.
6. **Root frame of i** for the fed-back pose: with ``anchor="simulated"`` (default) it is re-derived from
   the fed-back pose exactly as ``features.motion_features`` defines it (root joint projected on y = 0,
   facing = horizontal normal of the summed left-right hip/shoulder vectors; unsmoothed: a causal loop
   cannot use the data pipeline's centred Gaussian), so the kinematic root frame never drifts away from the
   simulated body; with ``anchor="kinematic"`` it is the root frame of step 4; with ``anchor="tracked"`` it is
   the root frame of step 4 moved by ``anchor_gain`` times the offset of the simulated pose from the target
   pose (root position, and facing measured the same unsmoothed way on both, so the gait's sway cancels).
   Re-basing on the body's facing every frame ("simulated") integrates that frame's facing error into the
   heading at the frame rate (``experiments/loop_options.py`` measures the anchors). Joint positions and
   velocities (backward difference of world positions times fps, as the data pipeline) in that frame.
7. **Phase** (``use_phase_module``): the aligned-PAE inference window of the simulated character
   (``phase.window.inference_window``): the last H + 1 simulated velocities (a ring buffer in the state),
   K artificial frames from the residual acceleration (faded out over them by default, ``mode="fade"``), and
   H - K predicted target frames i+K+1 .. i+H. The target frames come from the PAE decoder applied to the
   kinematic module's predicted phase parameters of the centre sample (``future_targets="decode"``, paper
   section 3.4: "reconstruct L_i and compute Q_i = D_p(L_i)"), or are the current target velocity held
   (``"hold"``). The window is normalised with the PAE's statistics (columns the PAE never saw move, and the
   joints above the root, to exactly 0: ``mask_static_window``) and ``phase_variables`` gives p_i (2 C S).
   With ``phase_smoothing`` > 0 (default 0.75) the centre window's per-channel (a, f, s) first pass a
   phase-locked filter (``smooth_phase``: the previous frame's shift advanced by its frequency, moved part of
   the way to the PEM's; state ``LoopState.phase_params``) and p_i is parameterised from the filtered values
   (``phase_from_params``). With ``phase_blend`` < 1 it is blended toward the predicted phase below.
   Without the phase module (``use_phase_module=False``) p_i is the kinematic module's own predicted phase
   output: the S_f = L/2 + 1 predicted samples (pe_x, pe_y) are used as they are for tau >= 0, and the past
   samples tau < 0 are extrapolated from the centre sample's (a, f, s): s(tau) = s - f tau,
   pe = (a cos 2 pi s, a sin 2 pi s) (the parameterisation ``phase_variables`` uses).
8. **Next state**: d_i (the prediction), the fed-back pose in its root frame, the predicted future
   trajectory of y_i (samples k = 1 .. L/2, root frame of i) mapped to world coordinates, the root frame of
   i pushed into the history ring buffer, the impulses.

Batching: ``rollout`` is ``lax.scan`` of ``pomp_step``; ``batch_rollout`` vmaps it over characters, each with
its own state (start position on a shared terrain, key, pushes / pulls) and controls. Jit at the edge
(``rollout_jit``, ``batch_rollout_jit``). ``LoopModels`` is a pytree whose static part is ``LoopConfig``.
"""


from pomp_jax.loop.build import (default_pairs, load_models, make_models, mask_static_inputs, mask_static_window,
                                 rest_pose)
from pomp_jax.loop.geometry import (advance_root, facing_yaw, heading, ring_ordered, ring_write, rotate_xz, rotate_y,
                                    world_positions, wrap_angle)
from pomp_jax.loop.phase import future_targets, phase_from_params, phase_from_prediction, smooth_phase
from pomp_jax.loop.step import (KinematicStage, assemble_x, batch_init, batch_rollout, batch_rollout_jit,
                                feedback_stage, init_state, initial_pose, kinematic_stage, next_state, pomp_step,
                                ramp_target, root_frame_motion,
                                rollout, rollout_jit, target_pose, trajectory_window)
from pomp_jax.loop.types import LoopConfig, LoopModels, LoopState, StepOutputs

__all__ = ["LoopConfig", "LoopModels", "LoopState", "StepOutputs", "make_models", "load_models", "init_state",
           "batch_init", "pomp_step", "ramp_target", "mask_static_inputs", "mask_static_window", "KinematicStage",
           "kinematic_stage", "feedback_stage", "root_frame_motion", "next_state", "initial_pose", "rollout",
           "batch_rollout", "rollout_jit",
           "batch_rollout_jit", "assemble_x", "target_pose", "trajectory_window", "advance_root", "facing_yaw",
           "default_pairs", "rest_pose", "world_positions", "rotate_xz", "rotate_y", "heading", "wrap_angle",
           "ring_write", "ring_ordered", "phase_from_prediction", "phase_from_params", "smooth_phase",
           "future_targets"]
