# diagnostic_aggregator analyzers for the isolation_monitor statuses, written by
# `python -m isolation_monitor.ros.analyzers /` (ros/analyzers.py): one group per namespace, each matching
# only its own namespace's statuses (`<ns>/deviation_monitor: <task>`, status_names.py), so rqt_robot_monitor shows
# every facility (and a simulation) apart, each group at its worst level. A group goes STALE when its statuses stop
# for `timeout` s. The launch file writes this for its `namespace` argument; `isolation-monitor up --analyzers FILE`
# for its namespace.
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
          regex: ['^deviation_monitor: interlock$']
          timeout: 5.0
        isolation:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Isolation
          regex: ['^deviation_monitor: isolation$', '^deviation_monitor: diagnosis$', '^deviation_monitor: isolation effectiveness$']
          timeout: 5.0
        modes:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Modes
          regex: ['^deviation_monitor: mode .*$']
          timeout: 5.0
        sensors:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Sensors
          regex: ['^deviation_monitor: sensor .*$']
          timeout: 5.0
        identifier:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Identifier
          regex: ['^modal_identifier: input$']
          timeout: 5.0
