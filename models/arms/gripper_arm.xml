<!-- A 4-DoF arm with a two-finger gripper. The arm's servos are `general` actuators with an
     affine bias (position servos with velocity damping), the fingers are closed and opened
     through a tendon by one more actuator, and the base and the palm are meshes
     (meshes/base.obj, meshes/palm.obj, made by scripts/gen-arm-meshes.py). Each mesh is drawn
     in the visual group (2) and the palm collides through a box in the collision group (3).
     Gravity on, tip site `grip_site` between the fingers. Written for the offbpg reach task's
     tests; MuJoCo 2.2. -->
<mujoco model="gripper_arm">
  <compiler angle="radian" autolimits="true" meshdir="meshes"/>
  <option timestep="0.002" integrator="implicit" gravity="0 0 -9.81"/>
  <size njmax="80" nconmax="40"/>
  <asset>
    <mesh name="base" file="base.obj"/>
    <mesh name="palm" file="palm.obj"/>
  </asset>
  <default>
    <joint damping="5" armature="0.05"/>
    <geom rgba="0.7 0.6 0.5 1"/>
    <general ctrllimited="true" biastype="affine"/>
    <default class="visual">
      <geom group="2" contype="0" conaffinity="0"/>
    </default>
    <default class="collision">
      <geom group="3" rgba="0.7 0.6 0.5 0.3"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="table" type="plane" size="1 1 0.1" rgba="0.8 0.75 0.7 1"/>
    <body name="base" pos="0 0 0">
      <geom name="base_mesh" class="visual" type="mesh" mesh="base" mass="4"/>
      <body name="turret" pos="0 0 0.1">
        <joint name="yaw" axis="0 0 1" range="-2.9 2.9"/>
        <geom name="turret" type="cylinder" size="0.05 0.04" pos="0 0 0.04" mass="2"/>
        <body name="upper_arm" pos="0 0 0.1">
          <joint name="shoulder" axis="0 1 0" range="-1.8 1.8"/>
          <geom name="upper_arm" type="capsule" fromto="0 0 0 0 0 0.32" size="0.04" mass="2.5"/>
          <body name="forearm" pos="0 0 0.32">
            <joint name="elbow" axis="0 1 0" range="-2.5 2.5"/>
            <geom name="forearm" type="capsule" fromto="0 0 0 0 0 0.28" size="0.03" mass="1.5"/>
            <body name="hand" pos="0 0 0.28">
              <joint name="wrist" axis="0 1 0" range="-2 2" damping="2" armature="0.02"/>
              <geom name="palm_mesh" class="visual" type="mesh" mesh="palm" mass="0.4"/>
              <geom name="palm_box" class="collision" type="box" size="0.025 0.05 0.025" pos="0 0 0.025" mass="0"/>
              <site name="grip_site" pos="0 0 0.1" size="0.01"/>
              <body name="finger_left" pos="0 0.015 0.05">
                <joint name="finger_left" type="slide" axis="0 1 0" range="0 0.035" damping="1" armature="0.001"/>
                <geom name="finger_left" type="box" size="0.008 0.005 0.03" pos="0 0.005 0.03" mass="0.05"/>
              </body>
              <body name="finger_right" pos="0 -0.015 0.05">
                <joint name="finger_right" type="slide" axis="0 -1 0" range="0 0.035" damping="1" armature="0.001"/>
                <geom name="finger_right" type="box" size="0.008 0.005 0.03" pos="0 -0.005 0.03" mass="0.05"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="target" mocap="true" pos="0.3 0 0.4">
      <geom name="target" type="sphere" size="0.02" contype="0" conaffinity="0" rgba="0.9 0.2 0.2 0.6"/>
    </body>
  </worldbody>
  <tendon>
    <fixed name="grip">
      <joint joint="finger_left" coef="0.5"/>
      <joint joint="finger_right" coef="0.5"/>
    </fixed>
  </tendon>
  <equality>
    <joint joint1="finger_left" joint2="finger_right"/>
  </equality>
  <actuator>
    <general name="yaw" joint="yaw" ctrlrange="-2.9 2.9" gainprm="600" biasprm="0 -600 -30"/>
    <general name="shoulder" joint="shoulder" ctrlrange="-1.8 1.8" gainprm="800" biasprm="0 -800 -40"/>
    <general name="elbow" joint="elbow" ctrlrange="-2.5 2.5" gainprm="500" biasprm="0 -500 -25"/>
    <general name="wrist" joint="wrist" ctrlrange="-2 2" gainprm="150" biasprm="0 -150 -8"/>
    <general name="gripper" tendon="grip" ctrlrange="0 0.035" gainprm="200" biasprm="0 -200 -10"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0.4 1.2 0.8 0.02 0.02" ctrl="0 0.4 1.2 0.8 0.02"/>
  </keyframe>
</mujoco>
