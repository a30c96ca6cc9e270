# Parameters of the recorder node (capsubot_bag): writes a rosbag2 bag (a
# directory with metadata.yaml and <name>_0.mcap), as `ros2 bag record -s mcap`.
# Load with: recorder --ros-args --params-file recorder.yaml
# `capsubot up --record BAG` sets `output` and `declared_topics`; the
# selection parameters below record every topic. To record a chosen set, add
# e.g. topics: ["/cmd_vel"] (an empty list cannot be written in a ROS
# parameter file, so it is left out).
/**/recorder:  # in any namespace (a plain "recorder:" is the root namespace's only)
  ros__parameters:
    # Bag directory to create; empty: rosbag2_YYYY_MM_DD-HH_MM_SS here.
    output: ""
    # Also record topics matching this regular expression; exclude those
    # matching `exclude` (both empty: everything).
    regex: ""
    exclude: ""
    # Seconds between looks for new topics (new publishers are picked up).
    discovery_interval: 0.1
    # Split into a new .mcap file after this many bytes (0: never; else >= 1024)
    # or seconds (0.0: never).
    max_bag_size: 0
    max_bag_duration: 0.0
    # Bytes of messages per zstd-compressed chunk.
    storage_chunk_size: 786432
    # Seconds after which a partly filled chunk is written and fsynced anyway:
    # bounds what a hard kill (SIGKILL) or a power loss takes of what the
    # recorder had received (bench/bench_recorder.py measures it).
    # 0.0: only full chunks, fsync at close.
    flush_interval: 0.1
    # Messages waiting for the writer thread before new ones are dropped
    # (drops are counted and reported, per topic and reason).
    max_queue: 200000
    # The topics to subscribe to at start, before they have a publisher, are
    # set by `capsubot up` (declared_topics: "NAME TYPE RELIABILITY DURABILITY"
    # items, the suite's topics from the node plan); others are discovered.
