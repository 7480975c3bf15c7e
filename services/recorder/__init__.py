"""Recorder service: writes every published message to an MCAP file with its protobuf schema."""
