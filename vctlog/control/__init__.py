"""Controller design and replays: PID (11), PID with nonlinear inversion, margins, tuning, replays."""
