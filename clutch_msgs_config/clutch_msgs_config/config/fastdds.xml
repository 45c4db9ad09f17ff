<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile of the clutch rig (the launchers and the tests point
  FASTDDS_DEFAULT_PROFILES_FILE here unless it is set). Only timing changes:
  - discovery: a participant that missed another's first announcements (a loaded 2-core
    machine) found it only at the next periodic one, 3 s later by default; measured here
    with a busy machine (load ~4): 4 of 8 rig starts waited 1.4-3 s for discovery, 0 of 8
    with this profile;
  - repair of lost samples: a reliable writer resends what a reader missed when the reader
    answers its heartbeat, sent every 3 s by default. A one-process lockstep run (~5x real
    time) lost signal samples on the way to the recorder, which had 7-221 of 301 of them
    when the plant ended (4 of 5 runs; the plant waits 2 s for them, then stops) and the
    controller's watchdog tripped while the plant waited for a state's repair (4 of 5);
    with a 50 ms heartbeat 0 of 5 and 0 of 5. Two-process runs: speed unchanged (1.6-1.9x
    either way, 4 runs each).
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="clutch_rig_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>10</count>
              <period><nanosec>50000000</nanosec></period>
            </initialAnnouncements>
            <leaseAnnouncement><nanosec>500000000</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="clutch_rig_writer" is_default_profile="true">
      <times>
        <heartbeat_period><sec>0</sec><nanosec>50000000</nanosec></heartbeat_period>
      </times>
    </data_writer>
  </profiles>
</dds>
