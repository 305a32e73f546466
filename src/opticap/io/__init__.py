"""Readers and writers of the file formats that opticap exchanges with other tools."""
