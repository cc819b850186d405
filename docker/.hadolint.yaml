# DL3008 (pin apt versions): the images track Debian bookworm's security updates instead.
ignored:
  - DL3008
failure-threshold: info
