"""The staged Real-Sim-Real planner: cached motion notes, a VLM-role backend, ACTION-IK, twin rollouts, the
predictor as visual verifier, and planning trials written as typed logs (see docs/planner.md)."""
