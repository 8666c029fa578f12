"""seod's experiments, package `seod_experiments`: the evaluation protocol of SEO.md §9, simulated drives,
replay of recordings and their decision logs — on top of the core (`seod`), the drivers and the world."""
