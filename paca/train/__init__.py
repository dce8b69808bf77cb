"""Training of the project's own `toy` model (see `paca.train.toy`)."""
