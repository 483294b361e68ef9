"""Learning: demonstrations to a model (augmentation, the joint VAE, training, evaluation, the report, the
goal region the model covers)."""
