"""The simulator side of ilgate: robosuite tasks, scripted experts and ``ilgate collect``.

tasks       one Task per task (get_task, TASKS): robosuite env, feature layout, phases and the
            state-based phase rule, geometry, success rule, operators and their expert,
            initial-state sampler and bins, calibration biases, safety limits, task card
controllers the action spaces (osc_pose, joint_position): robosuite config, task card fields,
            the projection in that space, the map from a task-space expert decision
projection  the OSC_POSE safety projection between a proposal and the controller
envs        SimEnv / make_env / apply_bias, shared by the collector and the gates
experts     the scripted expert of each task (made through Task.make_expert)
collect     episodes -> LeRobotDataset v3 + meta/ilgate.json
expert_check  success of each operator over seeds (python -m ilgate.sim.expert_check)
cameras     camera specs (--cameras NAME[:HxW]) and the offscreen renderer
registry    task -> simulator (make_env, task card, phase tracker, reactive expert): what the gates,
            the plant and ``ilgate collect`` look a task up in (robosuite's tasks, ALOHA's)
aloha       lerobot's ALOHA simulation (gym-aloha transfer-cube): its env adapter with SimEnv's members,
            ACT's scripted expert, collection with a camera video feature
"""

import os as _os

# MuJoCo picks its GL backend when it is first imported: offscreen EGL (no display needed; Mesa's
# software renderer where there is no GPU) unless the user chose one. Set before any submodule
# imports mujoco.
_os.environ.setdefault("MUJOCO_GL", "egl")
