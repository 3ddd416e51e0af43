<?xml version="1.0" encoding="UTF-8"?>
<!--
  The Fast DDS tuning of the piano mover's graph (piano_contract/middleware.py; docs/interfaces.md,
  "Middleware"). `piano run` points FASTRTPS_DEFAULT_PROFILES_FILE here unless it is set already.

  Only Fast DDS's own timing and sizes; every ROS QoS (reliability, history, depth, durability) still
  comes from the nodes' code, so a process without this file still speaks the graph's contract.

  nackSupressionDuration: after a writer sends a sample to a reliable reader in another process, it
  arms a timer of this length per reader (Fast DDS's default is 0 s, which wakes the writer's event
  thread once for every sample and reader). At 100 ms the timer is still running when the next
  sample comes, so the wake-ups nearly vanish (docs/BENCHMARKS.md, "Middleware profile"). The cost:
  a NACK for a sample that arrives within 100 ms of sending it is ignored, and the reader asks again
  at the next heartbeat. Over shared memory, which the graph uses on one machine, samples are not lost.

  heartbeatPeriod: how often a reliable writer announces what it has sent, so that a reader missing a
  sample asks for it (Fast DDS's default: 3 s). Right after two endpoints match, the first sample can
  miss a reader and, its NACK suppressed, wait for the next heartbeat: with 3 s, the first observation
  of a run reached the corners after the intermediate agent's proposal_timeout (2 s) in some runs. At
  100 ms such a repair takes at most about 0.1 s.

  Readers, resourceLimitsQos max_samples: how many received samples a keep_all reader holds before it
  refuses more (Fast DDS's default: 5,000; a keep_last reader holds its depth). The readers that are
  not in lockstep with the graph (the bringup's, the recorder's, the viz node's) are keep_all: one
  that falls behind on a busy machine keeps what it has not taken yet, and its writers, which keep
  the last 1,000 samples a reader has not acknowledged, then drop what it refused. 20,000 samples
  are about 13 s of the graph's step messages at one copy and 1,500 steps/s; the memory is taken only
  while a reader is behind (allocated_samples: 100 at first).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="piano_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
      <nackSupressionDuration>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </nackSupressionDuration>
    </times>
  </data_writer>
  <data_reader profile_name="piano_default_reader" is_default_profile="true">
    <topic>
      <resourceLimitsQos>
        <max_samples>20000</max_samples>
        <allocated_samples>100</allocated_samples>
      </resourceLimitsQos>
    </topic>
  </data_reader>
</profiles>
