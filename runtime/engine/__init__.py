"""The compiled engines: the EKF bank and the truth simulation."""
