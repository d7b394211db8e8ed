# Lightning Fabric: one process on the best available device (CPU fallback).
_target_: lightning_fabric.Fabric
accelerator: auto
devices: 1
strategy: auto
num_nodes: 1
precision: 32-true
