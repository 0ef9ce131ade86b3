"""The papers' experiments and the main job (`coadapt demo`)."""
