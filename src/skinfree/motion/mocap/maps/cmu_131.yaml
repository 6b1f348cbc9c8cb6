# CMU mocap database, the naming variant of subject 131 (Hips, LeftHip, LeftKnee, Chest...): source joint -> anny bone.
# Joints under `ignore` drive nothing on purpose (no warning is given for them).
joints:
  Hips: root
  lowerback: spine05
  Chest: spine03
  Chest2: spine01
  lowerneck: neck01
  Neck: neck03
  Head: head
  LeftHip: upperleg01.L
  LeftKnee: lowerleg01.L
  LeftAnkle: foot.L
  RightHip: upperleg01.R
  RightKnee: lowerleg01.R
  RightAnkle: foot.R
  LeftCollar: clavicle.L
  LeftShoulder: upperarm01.L
  LeftElbow: lowerarm01.L
  LeftWrist: wrist.L
  RightCollar: clavicle.R
  RightShoulder: upperarm01.R
  RightElbow: lowerarm01.R
  RightWrist: wrist.R
ignore: [LHipJoint, RHipJoint, LeftToe, RightToe, lhand, LFingers, LThumb, rhand, RFingers, RThumb]
# trunk, collars and feet keep anny's rest orientation (see cmu_motionbuilder.yaml); the limbs are turned onto
# the source's rest directions (arms hanging straight down, legs spread 20 degrees, vs anny's A-pose).
keep_rest: [lowerback, Chest, Chest2, lowerneck, Neck, Head, LeftCollar, RightCollar, LeftAnkle, RightAnkle]
