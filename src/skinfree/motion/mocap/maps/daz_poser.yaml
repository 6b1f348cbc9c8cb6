# Daz / Poser figures (hip, abdomen, chest, lButtock, lThigh, lShin, lFoot... as Poser and Daz Studio, and the
# Daz-friendly conversions of the CMU database, name them): source joint -> anny bone.
# The buttock joints sit between the hip and the thighs and drive nothing (anny's thighs hang from the root).
joints:
  hip: root
  abdomen: spine04
  chest: spine02
  neck: neck01
  head: head
  lThigh: upperleg01.L
  lShin: lowerleg01.L
  lFoot: foot.L
  rThigh: upperleg01.R
  rShin: lowerleg01.R
  rFoot: foot.R
  lCollar: clavicle.L
  lShldr: upperarm01.L
  lForeArm: lowerarm01.L
  lHand: wrist.L
  rCollar: clavicle.R
  rShldr: upperarm01.R
  rForeArm: lowerarm01.R
  rHand: wrist.R
ignore: [lButtock, rButtock, leftEye, rightEye, lToe, rToe, lowerJaw, figureHair, lThumb1, lThumb2, lThumb3,
         lIndex1, lIndex2, lIndex3, lMid1, lMid2, lMid3, lRing1, lRing2, lRing3, lPinky1, lPinky2, lPinky3,
         rThumb1, rThumb2, rThumb3, rIndex1, rIndex2, rIndex3, rMid1, rMid2, rMid3, rRing1, rRing2, rRing3,
         rPinky1, rPinky2, rPinky3]
# trunk, collars and feet keep anny's rest orientation (see cmu_motionbuilder.yaml)
keep_rest: [abdomen, chest, neck, head, lCollar, rCollar, lFoot, rFoot]
