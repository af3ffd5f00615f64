"""Stage 1, files in: BVH motion, HTK labels, the corpus folder (takes.csv + corpus.toml), mocap import."""
