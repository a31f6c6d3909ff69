"""Robot arm drivers: the simulated FR5 (the Fairino protocol driver comes with the hardware issue)."""
