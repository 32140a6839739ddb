"""What stages declare and return: output declarations, ragged rows, MCAP logs, Foxglove messages.

Pure data, no I/O (a leaf of the house): the store owns the codecs that write and read them.
"""

from vln3d.formats.mcap_log import McapLog, Schema
from vln3d.formats.outputs import Array, Blob, Compressed, Json, Mcap, OutputSpec, Ragged, RaggedValue

__all__ = ["Array", "Blob", "Compressed", "Json", "Mcap", "McapLog", "OutputSpec", "Ragged", "RaggedValue", "Schema"]
