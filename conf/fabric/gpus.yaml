# Every visible GPU of this node (and num_nodes nodes), one process each.
_target_: lightning_fabric.Fabric
accelerator: gpu
devices: -1
strategy: ddp
num_nodes: 1
precision: 32-true
