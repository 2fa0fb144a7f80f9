"""Pure rotation math shared by the envs and the data formats: 6-D rotations and axis-angle."""
