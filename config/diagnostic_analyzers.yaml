# diagnostic_aggregator analyzers for the isolation_monitor statuses (launch/isolation_monitor.launch.py starts
# the aggregator with this file): rqt_robot_monitor then shows them grouped under "Isolation monitor", each group
# at its worst level. The regexes match the status names of docs/ros.md with or without a namespace prefix
# (`lab1/isolation_monitor: mode 1 (pitch)`); every name matches exactly one group (test/test_package.py checks it
# against the names the nodes publish). A group goes STALE when its statuses stop for `timeout` s.
/**/analyzers:
  ros__parameters:
    path: Facility
    isolation_monitor:
      type: diagnostic_aggregator/AnalyzerGroup
      path: Isolation monitor
      analyzers:
        interlock:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Interlock
          regex: ['(.*/)?isolation_monitor: interlock']
          timeout: 5.0
        isolation:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Isolation
          regex: ['(.*/)?isolation_monitor: (isolation|diagnosis|isolation effectiveness)']
          timeout: 5.0
        modes:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Modes
          regex: ['(.*/)?isolation_monitor: mode .*']
          timeout: 5.0
        sensors:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Sensors
          regex: ['(.*/)?isolation_monitor: sensor .*']
          timeout: 5.0
        identifier:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Identifier
          regex: ['(.*/)?isolation_monitor: identifier']
          timeout: 5.0
