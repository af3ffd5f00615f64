"""Stage 4, generation: state durations (HTS rule), MLPG, and the factors → motion pipeline."""
