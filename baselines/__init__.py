"""Baseline methods compared against MC-Fusion: ORB monocular VO, DeepVO, EKF fusion."""
