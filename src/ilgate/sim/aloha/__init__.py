"""lerobot's ALOHA simulation (gym-aloha) as a simulator ilgate collects in and rolls out in.

env      AlohaSimEnv: gym-aloha's transfer-cube scene made by lerobot's env factory, with ilgate's
         SimEnv members (reset(seed), step -> StepResult, command_in_force, task_card, ...), one
         camera at a chosen size, the reward-level phase rule (TransferCubePhase)
expert   ACT's scripted transfer-cube expert: planned in the end-effector (mocap) scene, its joint
         trajectory replayed in the joint-space scene
collect  scripted episodes -> LeRobotDataset v3 (a video feature per camera) + ilgate's sidecar
"""

import os

# mujoco picks its offscreen GL backend once, when it is first imported (env.py imports ilgate.sim.envs,
# which imports mujoco): EGL must be chosen before that for headless frames. A process that imported
# mujoco earlier without MUJOCO_GL gets a UsageError saying so at the first frame.
os.environ.setdefault("MUJOCO_GL", "egl")
