# DeepMimic's humanoid3d character (pybullet_data/data/motions/humanoid3d_*.txt): source joint -> anny bone.
# Its chest joint sits 0.24 m above the root and turns the whole trunk; anny's mid-spine takes it.
joints:
  root: root
  chest: spine03
  neck: neck01
  right_hip: upperleg01.R
  right_knee: lowerleg01.R
  right_ankle: foot.R
  right_shoulder: upperarm01.R
  right_elbow: lowerarm01.R
  left_hip: upperleg01.L
  left_knee: lowerleg01.L
  left_ankle: foot.L
  left_shoulder: upperarm01.L
  left_elbow: lowerarm01.L
# trunk, neck and feet keep anny's rest orientation (see cmu_motionbuilder.yaml); the limbs are turned onto
# the source's rest directions (arms hanging straight down, legs straight, vs anny's A-pose).
keep_rest: [chest, neck, right_ankle, left_ankle]
