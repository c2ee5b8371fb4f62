"""Training: samples from the store -> mass, EE, EE-OOF and RND models -> a model bundle."""
