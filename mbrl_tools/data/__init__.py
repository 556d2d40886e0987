"""HDF5 trajectory logs, their reader and the sequence sampler."""
