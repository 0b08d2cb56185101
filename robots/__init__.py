"""Cadence robots: Pinocchio kinematics, MuJoCo models and closed-loop simulation."""
