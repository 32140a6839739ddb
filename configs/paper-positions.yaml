# configs/paper.yaml plus our one navigator extension: egocentric token positions on F_sem's 16
# cells (direction relative to the heading, distance; docs/navigation.md). The paper adds none.
base: paper.yaml
run:
  manifests: manifests/paper-positions
train_navigator:
  model:
    positions: true
