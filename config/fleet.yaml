# The fleet roster: every node that may join the Zenoh links, by id. Each id is the common name of
# its certificate (seo-pki issue DIR ID --role ROLE) and one key-expression chunk. Access control
# (default deny) is generated from this file for every session (seod.roster): a vehicle may only
# use its own key space, only edges serve offloads, only plants publish sensor frames.
key_prefix: seo
vehicles: [ego1, ego2, ego3, ego4]
edges: [edge0, edge1]
plants: [plant]
routers: [router]
