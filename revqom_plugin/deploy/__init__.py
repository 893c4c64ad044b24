"""Applications on top of the codec and the bitstream: codebook files and a UDP sender/receiver.

* :mod:`.codebook_cli` - ``revqom-codebook`` (export, inspect, diff codebook files);
* :mod:`.loopback` - a sender and a receiver process exchanging tile packets over UDP;
* :mod:`.synthetic_codes` - synthetic code maps for the loopback demo and the benchmarks.
"""
