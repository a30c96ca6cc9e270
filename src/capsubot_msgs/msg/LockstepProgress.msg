# How far one participant of a lockstep simulation has got (sim_node `pacing: lockstep`),
# on /lockstep/progress. The simulator advances its clock only as far as every
# participant's progress allows, so the simulated outcome does not depend on how busy the
# computer is (docs/simulator.md, "Lockstep").

# The participant: its fully qualified node name.
string node

# Simulated time up to which it has taken every input stamped at or before it and has
# published everything those inputs caused. A tool without inputs (`capsubot drive`)
# promises the time just before its next output.
builtin_interfaces/Time done_until

# What it publishes because of an input stamped t takes effect at t + lookahead or later
# (the driver: its schedule lead time); zero for the others.
builtin_interfaces/Duration lookahead

# The topics it publishes in lockstep (fully qualified) and, for each, how many messages it
# has published on it so far (the DDS publication sequence number of the last one). A
# subscriber that has taken that far on every such topic has all of them, whatever the
# order in which messages on different topics arrive.
string[] topics
uint64[] counts

# The topics it takes in lockstep (fully qualified), and the participants it has heard from
# that publish one of them (its upstream). The simulator does not advance while a
# participant's `upstream` lacks one it knows to publish one of its `inputs`: one that has
# not discovered a publisher yet would otherwise run on without that publisher's messages.
string[] inputs
string[] upstream

# True in the simulator's own progress: it owns the clock (the others recognise lockstep
# by it).
bool clock_owner

# Its last progress: it publishes nothing more; the others stop waiting for it once they
# have taken its messages up to `counts`.
bool leaving
