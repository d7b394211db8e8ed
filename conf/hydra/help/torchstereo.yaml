# The text of `python -m torchstereo --help` (Hydra's hydra/help group). The experiment list and
# the most used keys are generated from the configs' own comments (torchstereo.docs, through the
# torchstereo_help resolver), as are the config groups with their options.
app_name: torchstereo

header: |-
  torchstereo: Hotelling model-observer detectability (SNR with exact confidence intervals) of
  lesions in stereoscopic renderings of 3D voxel backgrounds (Zafar, Yesha & Badano, Opt.
  Express 22:22246, 2014). A run generates signal-absent and signal-present volumes, renders
  them (S: cameras and renderer), shows them (T: display), streams the images' moments and
  writes the SNR, its interval, K′ and sample images to <run dir>/results.h5 and TensorBoard.

  Usage: python -m torchstereo [experiment=NAME] [group=option ...] [key=value ...]
         python -m torchstereo -m experiment=NAME key=v1,v2   (a sweep, one run per value)

footer: |-
  Every key with its meaning, unit and allowed range: docs/config.md (python -m torchstereo.docs).
  The full composed configuration: python -m torchstereo --cfg job [overrides]
  Hydra's own flags (-m, --cfg, --resolve, -sc, hydra.run.dir=...): --hydra-help
  The same from Python: torchstereo.run(torchstereo.compose(["experiment=NAME", ...]))

template: |-
  ${hydra.help.header}

  == Experiments (experiment=NAME) ==
  ${torchstereo_help:experiments}

  == Config groups (group=option; [the current choice]) ==
  ${torchstereo_help:groups}

  == Most used keys (current value with these overrides) ==
  ${torchstereo_help:keys}

  ${hydra.help.footer}
