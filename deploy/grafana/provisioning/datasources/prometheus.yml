# Grafana datasource for deploy/compose.yaml: the compose Prometheus. The dashboard refers to it by uid.
apiVersion: 1
datasources:
  - name: Prometheus
    uid: prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false
    jsonData:
      timeInterval: 15s   # = scrape_interval, so $__rate_interval spans at least four scrapes
