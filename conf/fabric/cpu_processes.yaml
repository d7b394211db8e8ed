# Several CPU processes (gloo), spawned from this one; set devices to the process count.
_target_: lightning_fabric.Fabric  # what launches the ranks
                                   #   allowed: torchstereo.engine.single.make_fabric (one process:
                                   #     no Lightning import) | lightning_fabric.Fabric
accelerator: cpu         # device kind
                         #   allowed: auto | cpu | gpu | cuda | mps
devices: 2               # devices (processes) per node; -1: every visible GPU
                         #   unit: devices; allowed: integer ≥ 1 or -1
strategy: ddp_spawn      # how processes are launched
                         #   allowed: auto | ddp | ddp_spawn
num_nodes: 1             # nodes
                         #   unit: nodes; allowed: integer ≥ 1
precision: 32-true       # Fabric precision plug-in; the moments are float64 whatever it is
                         #   allowed: 32-true
