# Character Creator / iClone rigs (CC_Base_ joint names under RL_BoneRoot, centimetres): source joint -> anny bone.
# Their all-zero pose is often no rest pose (limbs pointing up): the limbs then take their rest direction from
# the rig's reference pose and their twist from the knee and elbow bending planes, and a bone kept at rest
# that the zero pose turns away is aligned by direction, with a warning (--rest-frame N names a T-pose frame).
# The pelvis, twist and share bones drive nothing (anny's thighs hang from the root, its own twist bones follow).
joints:
  CC_Base_Hip: root
  CC_Base_Waist: spine04
  CC_Base_Spine01: spine02
  CC_Base_Spine02: spine01
  CC_Base_NeckTwist01: neck01
  CC_Base_NeckTwist02: neck02
  CC_Base_Head: head
  CC_Base_L_Thigh: upperleg01.L
  CC_Base_L_Calf: lowerleg01.L
  CC_Base_L_Foot: foot.L
  CC_Base_R_Thigh: upperleg01.R
  CC_Base_R_Calf: lowerleg01.R
  CC_Base_R_Foot: foot.R
  CC_Base_L_Clavicle: clavicle.L
  CC_Base_L_Upperarm: upperarm01.L
  CC_Base_L_Forearm: lowerarm01.L
  CC_Base_L_Hand: wrist.L
  CC_Base_R_Clavicle: clavicle.R
  CC_Base_R_Upperarm: upperarm01.R
  CC_Base_R_Forearm: lowerarm01.R
  CC_Base_R_Hand: wrist.R
ignore: [RL_BoneRoot, CC_Base_BoneRoot, CC_Base_Pelvis, CC_Base_FacialBone, CC_Base_JawRoot, CC_Base_Teeth01,
         CC_Base_Teeth02, CC_Base_Tongue01, CC_Base_Tongue02, CC_Base_Tongue03, CC_Base_UpperJaw,
         CC_Base_L_ThighTwist01, CC_Base_L_ThighTwist02, CC_Base_L_CalfTwist01, CC_Base_L_CalfTwist02,
         CC_Base_L_KneeShareBone, CC_Base_L_UpperarmTwist01, CC_Base_L_UpperarmTwist02,
         CC_Base_L_ForearmTwist01, CC_Base_L_ForearmTwist02, CC_Base_L_ElbowShareBone, CC_Base_L_ToeBase,
         CC_Base_L_ToeBaseShareBone, CC_Base_L_Breast, CC_Base_L_RibsTwist, CC_Base_L_Eye, CC_Base_L_Thumb1,
         CC_Base_L_Thumb2, CC_Base_L_Thumb3, CC_Base_L_Index1, CC_Base_L_Index2, CC_Base_L_Index3,
         CC_Base_L_Mid1, CC_Base_L_Mid2, CC_Base_L_Mid3, CC_Base_L_Ring1, CC_Base_L_Ring2, CC_Base_L_Ring3,
         CC_Base_L_Pinky1, CC_Base_L_Pinky2, CC_Base_L_Pinky3, CC_Base_L_BigToeBase, CC_Base_L_IndexToeBase,
         CC_Base_L_MidToeBase, CC_Base_L_RingToeBase, CC_Base_L_PinkyToeBase, CC_Base_R_ThighTwist01,
         CC_Base_R_ThighTwist02, CC_Base_R_CalfTwist01, CC_Base_R_CalfTwist02, CC_Base_R_KneeShareBone,
         CC_Base_R_UpperarmTwist01, CC_Base_R_UpperarmTwist02, CC_Base_R_ForearmTwist01,
         CC_Base_R_ForearmTwist02, CC_Base_R_ElbowShareBone, CC_Base_R_ToeBase, CC_Base_R_ToeBaseShareBone,
         CC_Base_R_Breast, CC_Base_R_RibsTwist, CC_Base_R_Eye, CC_Base_R_Thumb1, CC_Base_R_Thumb2,
         CC_Base_R_Thumb3, CC_Base_R_Index1, CC_Base_R_Index2, CC_Base_R_Index3, CC_Base_R_Mid1,
         CC_Base_R_Mid2, CC_Base_R_Mid3, CC_Base_R_Ring1, CC_Base_R_Ring2, CC_Base_R_Ring3, CC_Base_R_Pinky1,
         CC_Base_R_Pinky2, CC_Base_R_Pinky3, CC_Base_R_BigToeBase, CC_Base_R_IndexToeBase,
         CC_Base_R_MidToeBase, CC_Base_R_RingToeBase, CC_Base_R_PinkyToeBase]
keep_rest: [CC_Base_Waist, CC_Base_Spine01, CC_Base_Spine02, CC_Base_NeckTwist01, CC_Base_NeckTwist02,
            CC_Base_Head, CC_Base_L_Clavicle, CC_Base_R_Clavicle, CC_Base_L_Foot, CC_Base_R_Foot]
