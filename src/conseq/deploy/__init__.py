"""Using what a run trained: TrainedPolicy (policy.pt), evaluating a run's agents on fresh or
held-out episodes, ONNX export, the UR bridge (ur_rtde) and the Stable-Baselines3 adapters.

Rule: reads run directories (conseq.run's files and config types); nothing below imports it.
``conseq.policy`` and ``conseq.sb3`` stay importable as the public paths of TrainedPolicy and
ConsequentialSAC.
"""
