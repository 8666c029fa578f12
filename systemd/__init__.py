"""The systemd units and sysusers.d file, installed as package data (seo-service install)."""
