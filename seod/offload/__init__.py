"""Offloading to an edge server over Zenoh (SEO.md §7).

Sans-I/O (no Zenoh): `policy` — the vehicle's decisions (δ̂ → ticks, back-off, acceptance, fallback
reasons, energy charges) with `accounting`, `replies` (reading an answer), `edges` (δ̂ per edge);
`admission` and `edf` — the edge's queue; `codec` — the message; `channel` — the uplink model.
Zenoh: `client` (OffloadClient, the vehicle's OffloadPort) over `transport` and `discovery`; `server`
(EdgeServer behind `seo-edge`) with `edge_identity` and `edge_replies`; `session` (sessions from
config/zenoh/*.json5 with the loopback/no-scouting rules enforced); `process` (a `seo-edge` child
process for tests and benchmarks). The modelled links (virtual edge, virtual fleet) are experiments:
seod_experiments.virtual_edge, .fleet_sim. The key scheme: seod.keyspace.
"""
