"""Online: the receding-horizon avoider, the MPC, alerts, committed tubes and cooperation."""
