<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile of the clutch rig (the launchers and the tests point
  FASTDDS_DEFAULT_PROFILES_FILE here unless it is set). Only discovery timing changes:
  a participant that missed another's first announcements (a loaded 2-core machine) found
  it only at the next periodic one, 3 s later by default; measured here with a busy machine
  (load ~4): 4 of 8 rig starts waited 1.4-3 s for discovery, 0 of 8 with this profile.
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
  </profiles>
</dds>
