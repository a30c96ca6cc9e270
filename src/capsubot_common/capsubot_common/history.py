"""How many samples a reliable, volatile publisher of the suite keeps for a slow subscriber.

A reliable KEEP_LAST writer drops its oldest sample once `depth` newer ones are
written, acknowledged or not: a recorder starved of CPU for longer than
depth / rate would miss them (its report counts them as missed_in_dds).
Commands and statuses go out at 10-50 Hz, so 1000 samples cover 20 s or more
of a stalled reader, for a few hundred kB. Latched (transient-local) topics keep
depth 1, so that a late joiner gets the latest sample only.
"""
RELIABLE_HISTORY_DEPTH = 1000
