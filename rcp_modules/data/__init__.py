"""Demonstrations: scripted experts, robomimic HDF5 files, replay buffers of action windows."""
