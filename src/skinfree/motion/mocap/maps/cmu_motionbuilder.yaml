# CMU mocap database, MotionBuilder-style naming (e.g. 01_01): source joint -> anny bone.
# Joints under `ignore` drive nothing on purpose (no warning is given for them).
joints:
  Hips: root
  LowerBack: spine05
  Spine: spine03
  Spine1: spine01
  Neck: neck01
  Neck1: neck03
  Head: head
  LeftUpLeg: upperleg01.L
  LeftLeg: lowerleg01.L
  LeftFoot: foot.L
  RightUpLeg: upperleg01.R
  RightLeg: lowerleg01.R
  RightFoot: foot.R
  LeftShoulder: clavicle.L
  LeftArm: upperarm01.L
  LeftForeArm: lowerarm01.L
  LeftHand: wrist.L
  RightShoulder: clavicle.R
  RightArm: upperarm01.R
  RightForeArm: lowerarm01.R
  RightHand: wrist.R
ignore: [LHipJoint, RHipJoint, LeftToeBase, RightToeBase, LeftFingerBase, LFingers, LThumb,
         RightFingerBase, RFingers, RThumb]
# trunk, collars and feet keep anny's rest orientation at the source's rest pose: the CMU skeleton puts the
# trunk joints on a straight vertical line and the collar joint at mid-chest, anny follows an S-curved spine
# with its clavicle at the sternum - a difference of skeleton, not of pose (aligning them would shrug the
# shoulders and straighten the neck). The limbs are turned onto the source's rest directions (T-pose arms,
# legs spread 20 degrees, vs anny's A-pose).
keep_rest: [LowerBack, Spine, Spine1, Neck, Neck1, Head, LeftShoulder, RightShoulder, LeftFoot, RightFoot]
