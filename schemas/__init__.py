"""The log format: topic names, schema names, metadata records and message codecs.

Everything that names a topic or a schema lives in :mod:`schemas.topics`; the codecs sit beside
it, one module per family (Foxglove protobuf, MAVLink JSON, simulator truth JSON), each keeping
its encode and decode side by side.
"""
