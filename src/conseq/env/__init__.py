"""The simulated arm and its tasks: the UR5e's kinematics (robot), the backends (sim), the tasks,
the batch engine, the Gymnasium environments and goal dictionaries, the planner and the rollout.

Rule: numpy, Gymnasium and MuJoCo only; nothing here imports the learner, a run or torch's models
(robot's torch forward kinematics aside).
"""
