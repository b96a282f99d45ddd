"""Logs: the recorder interface the loop writes to, the MCAP format, its reader and its protobuf schemas."""
