"""The simulator side of ilgate: robosuite tasks, scripted experts and ``ilgate collect``.

tasks       what each task is (feature layout, calibration biases, bins, safety limits, task card)
projection  the safety projection between a proposal and the controller
envs        SimEnv / make_env / apply_bias, shared by the collector and the gates
experts     scripted operators per task (OPERATORS, make_expert)
collect     episodes -> LeRobotDataset v3 + meta/ilgate.json
expert_check  success of each operator over seeds (python -m ilgate.sim.expert_check)
"""
