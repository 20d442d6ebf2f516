# Sensitivity variant of configs/paper.yaml: the fit law p(l) = p0 + p1 l (f(l) = l, the
# paper's affine law in l, 12 % off-grid frequency error) instead of basis auto.  It
# changes that one choice back and inherits the rest, the drive included (README
# "Sensitivity").
extends: paper.yaml
name: paper-affine-l
model:
  fit: {basis: l, degree: 1}          # VARIANT: the affine law in l
