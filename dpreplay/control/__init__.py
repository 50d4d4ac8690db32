"""DP control of thesis 3.3 and 5.6-5.7: reference models, controller, thrust allocation."""
