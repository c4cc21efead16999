"""Datasets, augmentation and the procedural training-data generator."""
