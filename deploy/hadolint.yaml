# hadolint settings for deploy/Dockerfile*, used by deploy/check.sh (hadolint --config deploy/hadolint.yaml).
failure-threshold: warning
ignored:
  # Debian/Ubuntu package versions are not pinned: the base images are pinned by tag, and exact
  # apt versions vanish from the archive at every point release, which would break rebuilds.
  - DL3008
