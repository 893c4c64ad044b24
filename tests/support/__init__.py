"""Builders of test fixtures: tiny OPV2V and DAIR-V2X-C data sets, byte mutations of messages."""
