# One process on the best available device (CPU fallback): Lightning Fabric's interface
# without importing Lightning for a world of one; any other setting builds a Fabric.
_target_: torchstereo.engine.single.make_fabric
accelerator: auto
devices: 1
strategy: auto
num_nodes: 1
precision: 32-true
