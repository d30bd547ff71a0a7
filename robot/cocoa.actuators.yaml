# CoCoA's actuators: which fieldbus and which device drives each actuated joint.
# Read by cocoa_db.control.actuators (load_actuators); the controller builds its buses from it.
#
#   bus: ethercat   a CiA 402 drive (Maxon EPOS3 70/10 EtherCAT) on the EtherCAT line;
#                   the slaves sit on the line in the order of this list
#   bus: dynamixel  a Dynamixel Protocol 1.0 servo (AX-18A) on the serial bus; id = its bus id
#   plant           the mechanics behind the drive (cocoa_db.control.joint_plant defaults):
#                   bowden (motor, gearhead, Bowden cable, joint sensor), torso (spindle),
#                   wheel_steer, wheel_drive, other (a geared motor, no cable); servo
#
# Thesis: Sections 2.2-2.4 and Table 1 (EPOS3 on the arms' first five joints, the torso and the
# eight wheel axes; AX-18A on the wrists and grippers).
joints:
  torso_lift:           {bus: ethercat, device: epos3, plant: torso}
  left_shoulder_yaw:    {bus: ethercat, device: epos3, plant: bowden}
  left_shoulder_pitch:  {bus: ethercat, device: epos3, plant: bowden}
  left_shoulder_roll:   {bus: ethercat, device: epos3, plant: bowden}
  left_elbow:           {bus: ethercat, device: epos3, plant: bowden}
  left_forearm_roll:    {bus: ethercat, device: epos3, plant: bowden}
  left_wrist_pitch:     {bus: dynamixel, device: ax18a, plant: servo, id: 1}
  left_wrist_yaw:       {bus: dynamixel, device: ax18a, plant: servo, id: 2}
  left_gripper:         {bus: dynamixel, device: ax18a, plant: servo, id: 3}
  right_shoulder_yaw:   {bus: ethercat, device: epos3, plant: bowden}
  right_shoulder_pitch: {bus: ethercat, device: epos3, plant: bowden}
  right_shoulder_roll:  {bus: ethercat, device: epos3, plant: bowden}
  right_elbow:          {bus: ethercat, device: epos3, plant: bowden}
  right_forearm_roll:   {bus: ethercat, device: epos3, plant: bowden}
  right_wrist_pitch:    {bus: dynamixel, device: ax18a, plant: servo, id: 4}
  right_wrist_yaw:      {bus: dynamixel, device: ax18a, plant: servo, id: 5}
  right_gripper:        {bus: dynamixel, device: ax18a, plant: servo, id: 6}
  wheel_fl_steer:       {bus: ethercat, device: epos3, plant: wheel_steer}
  wheel_fl_drive:       {bus: ethercat, device: epos3, plant: wheel_drive}
  wheel_fr_steer:       {bus: ethercat, device: epos3, plant: wheel_steer}
  wheel_fr_drive:       {bus: ethercat, device: epos3, plant: wheel_drive}
  wheel_rl_steer:       {bus: ethercat, device: epos3, plant: wheel_steer}
  wheel_rl_drive:       {bus: ethercat, device: epos3, plant: wheel_drive}
  wheel_rr_steer:       {bus: ethercat, device: epos3, plant: wheel_steer}
  wheel_rr_drive:       {bus: ethercat, device: epos3, plant: wheel_drive}
