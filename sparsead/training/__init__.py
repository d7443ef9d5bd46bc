"""Imitation training of SparseAD: data streams, K-means anchors, the training loop, curves."""
