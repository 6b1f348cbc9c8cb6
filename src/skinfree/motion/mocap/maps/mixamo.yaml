# Mixamo rigs (mixamorig: joint names, as Mixamo's FBX, converted to BVH, names them): source joint -> anny bone.
# Joints under `ignore` drive nothing on purpose (no warning is given for them).
joints:
  mixamorig:Hips: root
  mixamorig:Spine: spine04
  mixamorig:Spine1: spine02
  mixamorig:Spine2: spine01
  mixamorig:Neck: neck01
  mixamorig:Head: head
  mixamorig:LeftUpLeg: upperleg01.L
  mixamorig:LeftLeg: lowerleg01.L
  mixamorig:LeftFoot: foot.L
  mixamorig:RightUpLeg: upperleg01.R
  mixamorig:RightLeg: lowerleg01.R
  mixamorig:RightFoot: foot.R
  mixamorig:LeftShoulder: clavicle.L
  mixamorig:LeftArm: upperarm01.L
  mixamorig:LeftForeArm: lowerarm01.L
  mixamorig:LeftHand: wrist.L
  mixamorig:RightShoulder: clavicle.R
  mixamorig:RightArm: upperarm01.R
  mixamorig:RightForeArm: lowerarm01.R
  mixamorig:RightHand: wrist.R
ignore: [mixamorig:HeadTop_End, mixamorig:LeftEye, mixamorig:RightEye, mixamorig:LeftToeBase,
         mixamorig:LeftToe_End, mixamorig:RightToeBase, mixamorig:RightToe_End, mixamorig:LeftHandThumb1,
         mixamorig:LeftHandThumb2, mixamorig:LeftHandThumb3, mixamorig:LeftHandThumb4,
         mixamorig:LeftHandIndex1, mixamorig:LeftHandIndex2, mixamorig:LeftHandIndex3,
         mixamorig:LeftHandIndex4, mixamorig:LeftHandMiddle1, mixamorig:LeftHandMiddle2,
         mixamorig:LeftHandMiddle3, mixamorig:LeftHandMiddle4, mixamorig:LeftHandRing1,
         mixamorig:LeftHandRing2, mixamorig:LeftHandRing3, mixamorig:LeftHandRing4, mixamorig:LeftHandPinky1,
         mixamorig:LeftHandPinky2, mixamorig:LeftHandPinky3, mixamorig:LeftHandPinky4,
         mixamorig:RightHandThumb1, mixamorig:RightHandThumb2, mixamorig:RightHandThumb3,
         mixamorig:RightHandThumb4, mixamorig:RightHandIndex1, mixamorig:RightHandIndex2,
         mixamorig:RightHandIndex3, mixamorig:RightHandIndex4, mixamorig:RightHandMiddle1,
         mixamorig:RightHandMiddle2, mixamorig:RightHandMiddle3, mixamorig:RightHandMiddle4,
         mixamorig:RightHandRing1, mixamorig:RightHandRing2, mixamorig:RightHandRing3,
         mixamorig:RightHandRing4, mixamorig:RightHandPinky1, mixamorig:RightHandPinky2,
         mixamorig:RightHandPinky3, mixamorig:RightHandPinky4]
# trunk, collars and feet keep anny's rest orientation (see cmu_motionbuilder.yaml); the limbs are turned onto
# the rig's rest directions (Mixamo's T-pose) and take their twist from the knee and elbow bending planes.
keep_rest: [mixamorig:Spine, mixamorig:Spine1, mixamorig:Spine2, mixamorig:Neck, mixamorig:Head,
            mixamorig:LeftShoulder, mixamorig:RightShoulder, mixamorig:LeftFoot, mixamorig:RightFoot]
