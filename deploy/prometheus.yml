# Prometheus scrape config for `swarm monitor --prometheus`.
#
# 1. On a host that can reach the swarm's Zenoh network, run the monitor with a metrics port:
#
#      swarm monitor --config deploy/swarm.toml --prometheus 0.0.0.0:9108 --headless
#
#    (add --json > monitor.jsonl to keep a log as well, or run it under systemd). It serves
#    http://HOST:9108/metrics on its own registry: swarm_deadline_misses_total,
#    swarm_gain_updates_accepted_total, swarm_gain_updates_rejected_total{reason}, gauges such
#    as swarm_formation_error_meters and swarm_agent_alive, and the swarm_tick_seconds histogram.
#    Counters survive agent restarts (the monitor keeps an offset per restart).
#
# 2. Run Prometheus with this file:
#
#      prometheus --config.file=deploy/prometheus.yml
#      # or: docker run --network host -v $PWD/deploy/prometheus.yml:/etc/prometheus/prometheus.yml prom/prometheus
#
# 3. In Grafana add this Prometheus as a data source and import deploy/grafana-dashboard.json
#    (it asks for the data source: the DS_PROMETHEUS input).
#
# Agents publish telemetry at 5 Hz; a 1 s scrape keeps rates and the formation-error panel
# smooth. Raise it on large swarms.

global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: swarm-monitor
    scrape_interval: 1s
    scrape_timeout: 1s
    metrics_path: /metrics
    static_configs:
      - targets: ["127.0.0.1:9108"]   # host:port of `swarm monitor --prometheus`
        labels:
          swarm: demo                 # the [swarm].name of the config (one monitor per swarm)
