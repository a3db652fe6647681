"""The learner: population SAC, its actor heads, the replay and the update's batches (hindsight,
n-step), exploration noise, consequential action selection and the float precision.

Rule: builds on conseq.env (the robot's constants, the tasks' rewards) and conseq.approx (the
state approximators selection asks); knows nothing of run directories, studies or deployment.
"""
