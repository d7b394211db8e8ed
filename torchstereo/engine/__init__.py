"""The engine that drives Observers: schedule, stream state, the streaming loop, the β × a′ grid,
template training, analytic observers and run-folder outputs (docs/design.md, Pipeline)."""
