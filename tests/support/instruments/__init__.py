"""Stand-ins for lab instruments: an emulated SCPI programmable supply on 127.0.0.1."""
