"""Stand-ins for recordings: synthetic bags, and an independent reader of recorded ones."""
