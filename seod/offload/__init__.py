"""Offloading to an edge server over Zenoh (SEO.md §7).

- `client`  — OffloadClient: δ̂, non-blocking sends, deadline-bounded acceptance, fallback reasons
- `server`  — EdgeServer: the library behind `seo-edge` (validation, health, fault injection)
- `codec`   — the message: JSON header in the attachment, raw or zlib tensor bytes in the payload
- `channel` — Rayleigh-emulated or measured uplink, moving-average response estimate
- `session` — Zenoh sessions from config/zenoh/*.json5 with the loopback/no-scouting rules enforced
- `process` — start/stop a `seo-edge` child process on a free port (tests, benchmarks, demos)
"""
