# Every visible GPU of this node (and num_nodes nodes), one process each.
_target_: lightning_fabric.Fabric  # what launches the ranks
                                   #   allowed: torchstereo.engine.single.make_fabric (one process:
                                   #     no Lightning import) | lightning_fabric.Fabric
accelerator: gpu         # device kind
                         #   allowed: auto | cpu | gpu | cuda | mps
devices: -1              # devices (processes) per node; -1: every visible GPU
                         #   unit: devices; allowed: integer ≥ 1 or -1
strategy: ddp            # how processes are launched
                         #   allowed: auto | ddp | ddp_spawn
num_nodes: 1             # nodes
                         #   unit: nodes; allowed: integer ≥ 1
precision: 32-true       # Fabric precision plug-in; the moments are float64 whatever it is
                         #   allowed: 32-true
