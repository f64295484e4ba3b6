"""Open boundaries: the inlet and outlet buffers of the flume (walls are built in ``pisph.geometry``)."""
