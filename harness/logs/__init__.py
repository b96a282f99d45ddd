"""Logs: the loop's recorder interface, the MCAP log (metadata, writer and reader), its protobuf schemas."""
