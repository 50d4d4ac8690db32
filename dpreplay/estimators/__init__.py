"""The state estimators of thesis ch. 5-6: signal checks, the DVL logic, the two EKFs,
their declaration, parameters, diagnostics and the smoother."""
