# BVH files with SMPL joint names (Pelvis, L_Hip, Spine1... as SMPL-to-BVH converters write them):
# source joint -> anny bone. AMASS .npz files use the `smpl` map.
joints:
  Pelvis: root
  Spine1: spine04
  Spine2: spine02
  Spine3: spine01
  Neck: neck01
  Head: head
  L_Hip: upperleg01.L
  L_Knee: lowerleg01.L
  L_Ankle: foot.L
  R_Hip: upperleg01.R
  R_Knee: lowerleg01.R
  R_Ankle: foot.R
  L_Collar: clavicle.L
  L_Shoulder: upperarm01.L
  L_Elbow: lowerarm01.L
  L_Wrist: wrist.L
  R_Collar: clavicle.R
  R_Shoulder: upperarm01.R
  R_Elbow: lowerarm01.R
  R_Wrist: wrist.R
ignore: [L_Foot, R_Foot, L_Hand, R_Hand, Jaw, L_Eye, R_Eye]
# trunk, collars and feet keep anny's rest orientation (see cmu_motionbuilder.yaml)
keep_rest: [Spine1, Spine2, Spine3, Neck, Head, L_Collar, R_Collar, L_Ankle, R_Ankle]
