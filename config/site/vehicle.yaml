# A real vehicle's site config: `seo-service install` writes it to /etc/seod/site.yaml; edit it there.
# Everything not named here is the shipped default.yaml (`extends:`), found in the installed package.
extends: default.yaml
vehicle: ego1                       # this vehicle's id: its certificate's CN and its key chunk
can: {interface: socketcan, channel: can0}   # radar objects in, actuator commands out (config/seod.dbc)
ground_truth: null                  # a real vehicle has no plant status (collisions come from nowhere)
security:
  # The units hand the keys over by LoadCredential= and set SEOD_PKI to the credentials directory,
  # which wins over this path; this is where the files live (and what a run by hand uses).
  pki: /etc/seod/pki
  # An edge beside the road, on another host, is opt-in: list it here (mutual TLS, an IP literal)
  # and dial it under offload.connect. Without the list every endpoint must be loopback.
  # remote_endpoints: [tls/192.0.2.10:7447]
# offload:
#   connect: [tls/192.0.2.10:7447]  # the edge the vehicle dials (default: seo-edge on this host)
