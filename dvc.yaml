# The pipeline; each stage is a matrix over the grid that params.yaml gives.
# A stage lists exactly the params it reads, so a change reruns only what depends on it.
stages:
  generate:
    matrix:
      setting: ${grid.settings}
    cmd: python -m stages generate --setting ${item.setting}
    deps:
      - stages/generate.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/camera.py
      - pipeline/config.py
      - pipeline/cpu.py
      - pipeline/dataset.py
      - pipeline/errors.py
      - pipeline/generate.py
      - pipeline/physics.py
      - pipeline/scene.py
      - stages/__init__.py
      - stages/__main__.py
      - stages/common.py
      - stages/compose.py
      - stages/paths.py
    params:
      - cpu
      - seed
      - world
      - camera
      - generate
    outs:
      - data/sims/${item.setting}

  train_spynet:
    cmd: python -m stages train_spynet
    deps:
      - stages/train_spynet.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/camera.py
      - pipeline/config.py
      - pipeline/conv.py
      - pipeline/cpu.py
      - pipeline/dataset.py
      - pipeline/errors.py
      - pipeline/flow.py
      - pipeline/physics.py
      - pipeline/spynet.py
      - stages/__init__.py
      - stages/__main__.py
      - stages/common.py
      - stages/compose.py
      - stages/paths.py
      - data/sims
    params:
      - cpu
      - seed
      - grid.settings
      - flow.spynet
    outs:
      - models/spynet

  flow:
    matrix:
      setting: ${grid.settings}
      flow: ${grid.flows}
    cmd: python -m stages flow --setting ${item.setting} --flow ${item.flow}
    deps:
      - stages/flow.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/camera.py
      - pipeline/config.py
      - pipeline/conv.py
      - pipeline/cpu.py
      - pipeline/dataset.py
      - pipeline/errors.py
      - pipeline/flow.py
      - pipeline/physics.py
      - pipeline/scene.py
      - pipeline/spynet.py
      - pipeline/windows.py
      - stages/__init__.py
      - stages/__main__.py
      - stages/common.py
      - stages/compose.py
      - stages/paths.py
      - data/sims/${item.setting}
      - models/spynet   # read by the spynet entries only (a matrix has one deps list)
    params:
      - cpu
      - seed
      - buffer
      - flow.windows
      - flow.backward_splits
      - flow.${item.flow}
    outs:
      - data/flow/${item.setting}/${item.flow}
    metrics:
      - metrics/flow/${item.setting}/${item.flow}.json:
          cache: false

  proposals:
    matrix:
      setting: ${grid.settings}
      flow: ${grid.flows}
    cmd: python -m stages proposals --setting ${item.setting} --flow ${item.flow}
    deps:
      - stages/proposals.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/camera.py
      - pipeline/config.py
      - pipeline/conv.py
      - pipeline/cpu.py
      - pipeline/dataset.py
      - pipeline/detection.py
      - pipeline/errors.py
      - pipeline/flow.py
      - pipeline/launch.py
      - pipeline/metrics.py
      - pipeline/motion.py
      - pipeline/physics.py
      - pipeline/proposals.py
      - pipeline/scene.py
      - pipeline/spynet.py
      - stages/__init__.py
      - stages/__main__.py
      - stages/common.py
      - stages/compose.py
      - stages/paths.py
      - data/sims/${item.setting}
      - data/flow/${item.setting}/${item.flow}
    params:
      - cpu
      - buffer.q
      - world
    outs:
      - data/proposals/${item.setting}/${item.flow}
    metrics:
      - metrics/proposals/${item.setting}/${item.flow}.json:
          cache: false

  train:
    matrix: &train_matrix
      setting: ${grid.settings}
      flow: ${grid.flows}
      input: [buffer_flow]
    cmd: &train_cmd python -m stages train --setting ${item.setting} --flow ${item.flow} --input ${item.input}
    deps: &train_deps
      - stages/train.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/camera.py
      - pipeline/cnn.py
      - pipeline/cnn_inputs.py
      - pipeline/config.py
      - pipeline/conv.py
      - pipeline/cpu.py
      - pipeline/dataset.py
      - pipeline/errors.py
      - pipeline/flow.py
      - pipeline/physics.py
      - pipeline/scene.py
      - pipeline/spynet.py
      - pipeline/training.py
      - stages/__init__.py
      - stages/__main__.py
      - stages/common.py
      - stages/compose.py
      - stages/paths.py
      - data/sims/${item.setting}
      - data/flow/${item.setting}/${item.flow}
      - data/proposals/${item.setting}/${item.flow}
    params: &train_params
      - cpu
      - seed
      - buffer.q
      - world
      - train
    outs: &train_outs
      - models/${item.setting}/${item.flow}/${item.input}
    metrics: &train_metrics
      - dvclive/${item.setting}/${item.flow}/${item.input}/metrics.json:
          cache: false
    plots: &train_plots
      - dvclive/${item.setting}/${item.flow}/${item.input}/plots/metrics:
          x: step
          cache: false

  train_ablation:
    matrix:
      setting: ${grid.ablation.settings}
      flow: ${grid.ablation.flows}
      input: ${grid.ablation.inputs}
    cmd: *train_cmd
    deps: *train_deps
    params: *train_params
    outs: *train_outs
    metrics: *train_metrics
    plots: *train_plots

  train_variants:
    matrix:
      setting: ${grid.variants.settings}
      flow: ${grid.variants.flows}
      input: ${grid.variants.inputs}
    cmd: *train_cmd
    deps: *train_deps
    params: *train_params
    outs: *train_outs
    metrics: *train_metrics
    plots: *train_plots

  evaluate:
    matrix: &evaluate_matrix
      setting: ${grid.settings}
      flow: ${grid.flows}
      input: [buffer_flow]
    # One stage scores both estimators (ours, the thesis's) on the same windows, with the same CNN.
    cmd: &evaluate_cmd python -m stages evaluate --setting ${item.setting} --flow ${item.flow} --input ${item.input}
    deps: &evaluate_deps
      - stages/evaluate.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/camera.py
      - pipeline/cnn.py
      - pipeline/cnn_inputs.py
      - pipeline/config.py
      - pipeline/conv.py
      - pipeline/cpu.py
      - pipeline/dataset.py
      - pipeline/deanimate.py
      - pipeline/detection.py
      - pipeline/errors.py
      - pipeline/evaluation.py
      - pipeline/evidence.py
      - pipeline/flow.py
      - pipeline/launch.py
      - pipeline/metrics.py
      - pipeline/motion.py
      - pipeline/physics.py
      - pipeline/precision.py
      - pipeline/proposals.py
      - pipeline/scene.py
      - pipeline/spynet.py
      - pipeline/windows.py
      - stages/__init__.py
      - stages/__main__.py
      - stages/common.py
      - stages/compose.py
      - stages/paths.py
      - data/sims/${item.setting}
      - models/${item.setting}/${item.flow}/${item.input}
      - models/spynet
      - metrics/flow/${item.setting}/${item.flow}.json
    params: &evaluate_params
      - cpu
      - seed
      - buffer
      - flow
      - world
      - camera.sphere_segments
      - evaluate
    # headline.json is what `dvc metrics diff` and `dvc exp show` show; the full files are one target away
    # (`dvc metrics show metrics/mass/farneback/buffer_flow/ours.json`)
    outs: &evaluate_outs
      - metrics/${item.setting}/${item.flow}/${item.input}/ours.json:
          cache: false
      - metrics/${item.setting}/${item.flow}/${item.input}/thesis.json:
          cache: false
      - metrics/${item.setting}/${item.flow}/${item.input}/compare.json:
          cache: false
      - metrics/${item.setting}/${item.flow}/${item.input}/val:
          cache: false
    metrics: &evaluate_metrics
      - metrics/${item.setting}/${item.flow}/${item.input}/headline.json:
          cache: false
    plots: &evaluate_plots
      - metrics/${item.setting}/${item.flow}/${item.input}/ours_steps.csv:
          x: step
          cache: false
      - metrics/${item.setting}/${item.flow}/${item.input}/thesis_steps.csv:
          x: step
          cache: false

  evaluate_ablation:
    matrix:
      setting: ${grid.ablation.settings}
      flow: ${grid.ablation.flows}
      input: ${grid.ablation.inputs}
    cmd: *evaluate_cmd
    deps: *evaluate_deps
    params: *evaluate_params
    outs: *evaluate_outs
    metrics: *evaluate_metrics
    plots: *evaluate_plots

  evaluate_variants:
    matrix:
      setting: ${grid.variants.settings}
      flow: ${grid.variants.flows}
      input: ${grid.variants.inputs}
    cmd: *evaluate_cmd
    deps: *evaluate_deps
    params: *evaluate_params
    outs: *evaluate_outs
    metrics: *evaluate_metrics
    plots: *evaluate_plots

  report:
    cmd: python -m stages report
    deps:
      - stages/report.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/camera.py
      - pipeline/cnn.py
      - pipeline/cnn_inputs.py
      - pipeline/config.py
      - pipeline/conv.py
      - pipeline/cpu.py
      - pipeline/deanimate.py
      - pipeline/detection.py
      - pipeline/errors.py
      - pipeline/evaluation.py
      - pipeline/evidence.py
      - pipeline/flow.py
      - pipeline/generate.py
      - pipeline/launch.py
      - pipeline/metrics.py
      - pipeline/motion.py
      - pipeline/physics.py
      - pipeline/precision.py
      - pipeline/proposals.py
      - pipeline/report.py
      - pipeline/scene.py
      - pipeline/spynet.py
      - stages/__init__.py
      - stages/__main__.py
      - stages/common.py
      - stages/compose.py
      - stages/paths.py
      - reference/thesis_results.json
      - experiments/choices.json
      - experiments/buffer_q.json
      - metrics
      - dvclive
      - models
    params:
      - cpu
      - seed
      - grid
      - buffer
      - generate
      - camera
      - flow
      - world
      - train.crop
      - train.size
      - train.iterations
      - evaluate
    outs:
      - reports:
          cache: false
