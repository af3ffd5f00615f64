"""Stage 3, the model: parameters and model file, the HMM kernels (forward–backward, Viterbi), EM training, forced alignment."""
