# The ten contact cases: the robot rests on one of its five links (floor_link) and rolls over one of
# that link's two ends (pivot_joint). The model labels of the paper (theta1..theta4, phi; links 1..5)
# follow from the pair (fivebar_ros.model.cases): link 3 is the floor link, theta2 the pivot, chain A
# (link 2, theta1, link 1) starts at the pivot, chain B (theta3, link 4, theta4, link 5) at the far
# end of link 3, and the coupling between link 1 and link 5 is the model's passive theta5.
# `arrangement` is the paper's Fig. 4 label, i.e. which model joints are actuated:
#   A (theta1, theta4), B (theta2, theta5), C (theta1, theta3), D (theta2, theta4), E (theta5, theta3).
# It is checked against the topology when the file is loaded.
# `next` is the case after landing (rolling on in the same direction): the new floor link is the
# model's link 2 and the new pivot the model's theta1 joint. Rolling "forward" goes
# A -> B -> C -> D -> E -> A; the *_rev cases roll the other way.
cases:
  A:     {floor_link: base_link,           pivot_joint: left_base_joint,   arrangement: A, next: B}
  B:     {floor_link: left_proximal_link,  pivot_joint: left_motor_joint,  arrangement: B, next: C}
  C:     {floor_link: left_distal_link,    pivot_joint: coupling_joint,    arrangement: C, next: D}
  D:     {floor_link: right_distal_link,   pivot_joint: right_motor_joint, arrangement: D, next: E}
  E:     {floor_link: right_proximal_link, pivot_joint: right_base_joint,  arrangement: E, next: A}
  A_rev: {floor_link: base_link,           pivot_joint: right_base_joint,  arrangement: A, next: B_rev}
  B_rev: {floor_link: right_proximal_link, pivot_joint: right_motor_joint, arrangement: B, next: C_rev}
  C_rev: {floor_link: right_distal_link,   pivot_joint: coupling_joint,    arrangement: C, next: D_rev}
  D_rev: {floor_link: left_distal_link,    pivot_joint: left_motor_joint,  arrangement: D, next: E_rev}
  E_rev: {floor_link: left_proximal_link,  pivot_joint: left_base_joint,   arrangement: E, next: A_rev}
