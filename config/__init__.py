"""seod's shipped configuration (data only), installed as `seod.share.config`; see seod.resources."""
