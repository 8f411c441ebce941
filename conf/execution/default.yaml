# No key set: training runs the joint recipe (execution/joint.yaml); task=evaluate runs a trained policy
# in the recipe its run recorded. A key set on the command line (execution.phase_screen=false) changes
# that one key.
turns: null
fill: null
phase_screen: null
