# SMPL / SMPL-H / SMPL-X body joints (AMASS), SMPL joint names: source joint -> anny bone.
joints:
  pelvis: root
  spine1: spine04
  spine2: spine02
  spine3: spine01
  neck: neck01
  head: head
  left_hip: upperleg01.L
  left_knee: lowerleg01.L
  left_ankle: foot.L
  right_hip: upperleg01.R
  right_knee: lowerleg01.R
  right_ankle: foot.R
  left_collar: clavicle.L
  left_shoulder: upperarm01.L
  left_elbow: lowerarm01.L
  left_wrist: wrist.L
  right_collar: clavicle.R
  right_shoulder: upperarm01.R
  right_elbow: lowerarm01.R
  right_wrist: wrist.R
ignore: [left_foot, right_foot]
# trunk, collars and feet keep anny's rest orientation (see cmu_motionbuilder.yaml); the limbs are turned onto
# SMPL's T-pose rest directions.
keep_rest: [spine1, spine2, spine3, neck, head, left_collar, right_collar, left_ankle, right_ankle]
