# Loads every dashboard JSON in /etc/grafana/dashboards (deploy/grafana/dashboards mounted there).
apiVersion: 1
providers:
  - name: panodepth
    folder: panodepth
    type: file
    disableDeletion: true
    allowUiUpdates: false
    updateIntervalSeconds: 30
    options:
      path: /etc/grafana/dashboards
      foldersFromFilesStructure: false
