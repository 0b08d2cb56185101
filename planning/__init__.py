"""Cadence planning: from a learned Skill to an executable trajectory (risk, MPC, OMPL, Ruckig)."""
