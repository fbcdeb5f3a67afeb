"""WOLF world model: the RSSM, its training, evaluation, export and HDF5 sequence loading.

Consumes observation/action arrays; imports numpy, torch and h5py, no other project package.
"""
