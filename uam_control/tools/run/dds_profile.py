"""The Fast DDS profile of a ``uam-case`` run (``FASTRTPS_DEFAULT_PROFILES_FILE``, unless
the environment gives a profile of its own), :func:`fastdds_profile`:

* participant announcements 10 at 0.1 s, then every 0.5 s instead of Fast DDS's 5 and 3
  s. Nodes started at once miss each other's first announcements on this loaded machine,
  and an endpoint matched only at the next announcement held tick 0 back by 2-3 s.
  Discovery and transports otherwise stay as ROS_AUTOMATIC_DISCOVERY_RANGE makes them
  (LOCALHOST: checked, no packet on the external interface);
* every stack topic (and a composed process's tick bundle, uam_control.ros.bundle), its
  writers and its readers, in a DDS partition of the run's own
  (:func:`uam_control.ros.interface.run_partition` of a random token of this launcher
  process, so one process's runs, which never overlap, share it): a publisher or a
  listener without this profile (``ros2 topic pub`` from another shell, another run, a
  replay, a second controller) is never matched with the run's endpoints. The graph
  still shows it; the nodes log it as foreign (docs/decisions.md, "Loop integrity").
  Services, /parameter_events and /rosout stay in the default partition;
* every stack writer heartbeats every 50 ms instead of Fast DDS's 3 s. A reliable reader
  that lost a sample in the transport (the recorder, descheduled while ten thousand
  samples a second arrive) asks for it again only when a heartbeat comes, and the
  writer's history must still hold it then: with 3 s heartbeats and a 1 s history, a
  quiet real-time run on this two-core machine lost a stretch of 9 to 330 samples in 6 of
  9 runs; with 50 ms heartbeats and the 5 s history (``PUBLISHER_DEPTH``), in 0 of 8
  (docs/decisions.md section 23).
"""
from __future__ import annotations

import secrets
from pathlib import Path
from typing import MutableMapping, Sequence

from uam_control.ros.bundle import BUNDLE_TOPIC
from uam_control.ros.interface import FASTDDS_PROFILES_VARIABLE, STACK_TOPIC_NAMES, run_partition

#: The heartbeat period of the run's stack writers (see above).
HEARTBEAT_NS = 50_000_000
WRITER_TIMES = ('      <times><heartbeatPeriod><sec>0</sec>'
                f'<nanosec>{HEARTBEAT_NS}</nanosec></heartbeatPeriod></times>\n')

#: The run token of this launcher process (its partition's name).
RUN_TOKEN = secrets.token_hex(8)


def fastdds_profile(partition: str | None, extra_topics: Sequence[str] = ()) -> str:
    """The Fast DDS XML profile of a run (see above); ``partition`` None: none.
    ``extra_topics``: more topics of the run in its partition (the ros2_control interface's)."""
    endpoints = ''
    if partition is not None:
        for topic in sorted(STACK_TOPIC_NAMES | {BUNDLE_TOPIC} | set(extra_topics)):
            for kind in ('data_writer', 'data_reader'):
                times = WRITER_TIMES if kind == 'data_writer' else ''
                endpoints += (f'    <{kind} profile_name="{topic}">\n'
                              f'      <qos><partition><names><name>{partition}</name></names>'
                              f'</partition></qos>\n{times}'
                              f'    </{kind}>\n')
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="uam_fast_discovery" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>10</count>
              <period><sec>0</sec><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
            <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
{endpoints}  </profiles>
</dds>
"""


def use_run_profile(env: MutableMapping[str, str], run_dir: Path,
                    extra_topics: Sequence[str] = ()) -> str | None:
    """Give a run its partition: write the profile to ``run_dir/fastdds.xml`` and name it in
    ``env`` (the nodes' environment); the partition. None, and nothing written, when ``env``
    already names a profile: the user's own (for example to share one with a listener) is
    used as it is."""
    if env.get(FASTDDS_PROFILES_VARIABLE):
        return None
    partition = run_partition(RUN_TOKEN)
    xml = run_dir / 'fastdds.xml'
    xml.write_text(fastdds_profile(partition, extra_topics=extra_topics))
    env[FASTDDS_PROFILES_VARIABLE] = str(xml)
    return partition
