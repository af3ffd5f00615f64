"""Stage 2, the body: skeleton and forward kinematics, the Motion type, joint folding, static vectors and Δ/Δ² features."""
