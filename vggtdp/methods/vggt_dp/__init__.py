"""VGGT-DP: a trainable projector over the frozen VGGT aggregator's cached tokens."""
