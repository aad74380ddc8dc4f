"""What is specific to the paper: its two examples (team builders with the documented defaults
for everything the paper leaves open), their presets, ``mowr-jax reproduce`` and its figures.

Nothing else in the package depends on this subpackage's choices: studies, tuning and the
worst-case search work on any team builder; these are two builders among others.
"""
