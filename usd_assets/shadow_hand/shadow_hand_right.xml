<!-- Derived by tools/build_hand_assets.py from upstream/ (Apache-2.0, see upstream/LICENSE.md). Do not edit. -->
<mujoco model="shadow_hand_right">
  <compiler angle="radian" meshdir="upstream/stls/hand" />
  <default>
    <default class="robot0:asset_class">
      <geom friction="1 0.005 0.001" condim="3" margin="0.0005" contype="1" conaffinity="1" />
      <joint limited="true" damping="0.1" armature="0.001" margin="0.01" frictionloss="0.001" />
      <site size="0.005" rgba="0.4 0.9 0.4 1" />
      <general ctrllimited="true" forcelimited="true" />
    </default>
    <default class="robot0:D_Touch">
      <site type="box" size="0.009 0.004 0.013" pos="0 -0.004 0.018" rgba="0.8 0.8 0.8 0.15" group="4" />
    </default>
    <default class="robot0:DC_Hand">
      <geom material="robot0:MatColl" contype="1" conaffinity="0" group="4" />
    </default>
    <default class="robot0:D_Vizual">
      <geom material="robot0:MatViz" contype="0" conaffinity="0" group="1" type="mesh" />
    </default>
    <default class="robot0:free">
      <joint type="free" damping="0" armature="0" limited="false" />
    </default>
  </default>
  <asset>
    <texture name="robot0:texplane" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.15 0.2" width="512" height="512" />
    <texture name="robot0:texgeom" type="cube" builtin="flat" mark="cross" width="127" height="127" rgb1="0.3 0.6 0.5" rgb2="0.3 0.6 0.5" markrgb="0 0 0" random="0.01" />
    <material name="robot0:MatGnd" reflectance="0.5" texture="robot0:texplane" texrepeat="1 1" texuniform="true" />
    <material name="robot0:MatColl" specular="1" shininess="0.3" reflectance="0.5" rgba="0.4 0.5 0.6 1" />
    <material name="robot0:MatViz" specular="0.75" shininess="0.1" reflectance="0.5" rgba="0.93 0.93 0.93 1" />
    <material name="robot0:object" texture="robot0:texgeom" texuniform="false" />
    <material name="floor_mat" specular="0" shininess="0.5" reflectance="0" rgba="0.2 0.2 0.2 0" />
    <mesh name="robot0:palm" scale="0.001 0.001 0.001" file="palm.stl" />
    <mesh name="robot0:knuckle" scale="0.001 0.001 0.001" file="knuckle.stl" />
    <mesh name="robot0:F3" scale="0.001 0.001 0.001" file="F3.stl" />
    <mesh name="robot0:F2" scale="0.001 0.001 0.001" file="F2.stl" />
    <mesh name="robot0:F1" scale="0.001 0.001 0.001" file="F1.stl" />
    <mesh name="robot0:lfmetacarpal" scale="0.001 0.001 0.001" file="lfmetacarpal.stl" />
    <mesh name="robot0:TH3_z" scale="0.001 0.001 0.001" file="TH3_z.stl" />
    <mesh name="robot0:TH2_z" scale="0.001 0.001 0.001" file="TH2_z.stl" />
    <mesh name="robot0:TH1_z" scale="0.001 0.001 0.001" file="TH1_z.stl" />
  </asset>
  <worldbody>
    <body name="robot0:palm" pos="0 0 0" childclass="robot0:asset_class">
      <inertial pos="0.006 0 0.036" quat="0.716 0.044 0.075 0.693" mass="0.3" diaginertia="0.001 0.001 0.001" />
      <geom class="robot0:D_Vizual" name="robot0:V_palm" mesh="robot0:palm" />
      <geom class="robot0:DC_Hand" name="robot0:C_palm0" type="box" pos="0.011 0 0.038" size="0.032 0.0111 0.049" rgba="0.4 0.5 0.6 0.1" />
      <geom class="robot0:DC_Hand" name="robot0:C_palm1" type="box" pos="-0.032 0 0.014" size="0.011 0.0111 0.025" rgba="0.4 0.5 0.6 0.1" />
      <body name="robot0:ffknuckle" pos="0.033 0 0.095">
        <inertial pos="0 0 0" quat="0.52 0.854 0.006 -0.003" mass="0.008" diaginertia="1e-05 1e-05 1e-05" />
        <joint name="robot0:FFJ3" type="hinge" pos="0 0 0" axis="0 1 0" range="-0.349 0.349" user="1103" />
        <geom class="robot0:D_Vizual" name="robot0:V_ffknuckle" mesh="robot0:knuckle" />
        <body name="robot0:ffproximal" pos="0 0 0">
          <inertial pos="0 0 0.023" quat="0.707 -0.004 0.004 0.707" mass="0.014" diaginertia="1e-05 1e-05 1e-05" />
          <joint name="robot0:FFJ2" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.571" user="1102" />
          <geom class="robot0:D_Vizual" name="robot0:V_ffproximal" mesh="robot0:F3" />
          <geom class="robot0:DC_Hand" name="robot0:C_ffproximal" type="capsule" pos="0 0 0.0225" size="0.01 0.0225" />
          <body name="robot0:ffmiddle" pos="0 0 0.045">
            <inertial pos="0 0 0.011" quat="0.707 0 0 0.707" mass="0.012" diaginertia="1e-05 1e-05 1e-05" />
            <joint name="robot0:FFJ1" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.571" user="1101" />
            <geom class="robot0:D_Vizual" name="robot0:V_ffmiddle" mesh="robot0:F2" />
            <geom class="robot0:DC_Hand" name="robot0:C_ffmiddle" type="capsule" pos="0 0 0.0125" size="0.00805 0.0125" />
            <body name="robot0:ffdistal" pos="0 0 0.025">
              <inertial pos="0 0 0.015" quat="0.707 -0.003 0.003 0.707" mass="0.01" diaginertia="1e-05 1e-05 1e-05" />
              <joint name="robot0:FFJ0" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.571" user="1100" />
              <geom class="robot0:D_Vizual" name="robot0:V_ffdistal" pos="0 0 0.001" mesh="robot0:F1" />
              <geom class="robot0:DC_Hand" name="robot0:C_ffdistal" type="capsule" pos="0 0 0.012" size="0.00705 0.012" condim="4" />
              <site name="robot0:S_fftip" pos="0 0 0.026" group="3" />
              <site class="robot0:D_Touch" name="robot0:Tch_fftip" />
            </body>
          </body>
        </body>
      </body>
      <body name="robot0:mfknuckle" pos="0.011 0 0.099">
        <inertial pos="0 0 0" quat="0.52 0.854 0.006 -0.003" mass="0.008" diaginertia="1e-05 1e-05 1e-05" />
        <joint name="robot0:MFJ3" type="hinge" pos="0 0 0" axis="0 1 0" range="-0.349 0.349" user="1107" />
        <geom class="robot0:D_Vizual" name="robot0:V_mfknuckle" mesh="robot0:knuckle" />
        <body name="robot0:mfproximal" pos="0 0 0">
          <inertial pos="0 0 0.023" quat="0.707 -0.004 0.004 0.707" mass="0.014" diaginertia="1e-05 1e-05 1e-05" />
          <joint name="robot0:MFJ2" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.571" user="1106" />
          <geom class="robot0:D_Vizual" name="robot0:V_mfproximal" mesh="robot0:F3" />
          <geom class="robot0:DC_Hand" name="robot0:C_mfproximal" type="capsule" pos="0 0 0.0225" size="0.01 0.0225" />
          <body name="robot0:mfmiddle" pos="0 0 0.045">
            <inertial pos="0 0 0.012" quat="0.707 0 0 0.707" mass="0.012" diaginertia="1e-05 1e-05 1e-05" />
            <joint name="robot0:MFJ1" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.571" user="1105" />
            <geom class="robot0:D_Vizual" name="robot0:V_mfmiddle" mesh="robot0:F2" />
            <geom class="robot0:DC_Hand" name="robot0:C_mfmiddle" type="capsule" pos="0 0 0.0125" size="0.00805 0.0125" />
            <body name="robot0:mfdistal" pos="0 0 0.025">
              <inertial pos="0 0 0.015" quat="0.707 -0.003 0.003 0.707" mass="0.01" diaginertia="1e-05 1e-05 1e-05" />
              <joint name="robot0:MFJ0" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.571" user="1104" />
              <geom class="robot0:D_Vizual" name="robot0:V_mfdistal" mesh="robot0:F1" />
              <geom class="robot0:DC_Hand" name="robot0:C_mfdistal" type="capsule" pos="0 0 0.012" size="0.00705 0.012" condim="4" />
              <site name="robot0:S_mftip" pos="0 0 0.026" group="3" />
              <site class="robot0:D_Touch" name="robot0:Tch_mftip" />
            </body>
          </body>
        </body>
      </body>
      <body name="robot0:rfknuckle" pos="-0.011 0 0.095">
        <inertial pos="0 0 0" quat="0.52 0.854 0.006 -0.003" mass="0.008" diaginertia="1e-05 1e-05 1e-05" />
        <joint name="robot0:RFJ3" type="hinge" pos="0 0 0" axis="0 1 0" range="-0.349 0.349" user="1111" />
        <geom class="robot0:D_Vizual" name="robot0:V_rfknuckle" mesh="robot0:knuckle" />
        <body name="robot0:rfproximal" pos="0 0 0">
          <inertial pos="0 0 0.023" quat="0.707 -0.004 0.004 0.707" mass="0.014" diaginertia="1e-05 1e-05 1e-05" />
          <joint name="robot0:RFJ2" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.571" user="1110" />
          <geom class="robot0:D_Vizual" name="robot0:V_rfproximal" mesh="robot0:F3" />
          <geom class="robot0:DC_Hand" name="robot0:C_rfproximal" type="capsule" pos="0 0 0.0225" size="0.01 0.0225" />
          <body name="robot0:rfmiddle" pos="0 0 0.045">
            <inertial pos="0 0 0.012" quat="0.707 0 0 0.707" mass="0.012" diaginertia="1e-05 1e-05 1e-05" />
            <joint name="robot0:RFJ1" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.571" user="1109" />
            <geom class="robot0:D_Vizual" name="robot0:V_rfmiddle" mesh="robot0:F2" />
            <geom class="robot0:DC_Hand" name="robot0:C_rfmiddle" type="capsule" pos="0 0 0.0125" size="0.00805 0.0125" />
            <body name="robot0:rfdistal" pos="0 0 0.025">
              <inertial pos="0 0 0.015" quat="0.707 -0.003 0.003 0.707" mass="0.01" diaginertia="1e-05 1e-05 1e-05" />
              <joint name="robot0:RFJ0" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.571" user="1108" />
              <geom class="robot0:D_Vizual" name="robot0:V_rfdistal" mesh="robot0:F1" pos="0 0 0.001" />
              <geom class="robot0:DC_Hand" name="robot0:C_rfdistal" type="capsule" pos="0 0 0.012" size="0.00705 0.012" condim="4" />
              <site name="robot0:S_rftip" pos="0 0 0.026" group="3" />
              <site class="robot0:D_Touch" name="robot0:Tch_rftip" />
            </body>
          </body>
        </body>
      </body>
      <body name="robot0:lfmetacarpal" pos="-0.017 0 0.044">
        <inertial pos="-0.014 0.001 0.014" quat="0.709 -0.092 -0.063 0.696" mass="0.075" diaginertia="1e-05 1e-05 1e-05" />
        <joint name="robot0:LFJ4" type="hinge" pos="0 0 0" axis="0.571 0 0.821" range="0 0.785" user="1116" />
        <geom class="robot0:D_Vizual" name="robot0:V_lfmetacarpal" pos="-0.016 0 -0.023" mesh="robot0:lfmetacarpal" />
        <geom class="robot0:DC_Hand" name="robot0:C_lfmetacarpal" type="box" pos="-0.0165 0 0.01" size="0.0095 0.0111 0.025" rgba="0.4 0.5 0.6 0.2" />
        <body name="robot0:lfknuckle" pos="-0.017 0 0.044">
          <inertial pos="0 0 0" quat="0.52 0.854 0.006 -0.003" mass="0.008" diaginertia="1e-05 1e-05 1e-05" />
          <joint name="robot0:LFJ3" type="hinge" pos="0 0 0" axis="0 1 0" range="-0.349 0.349" user="1115" />
          <geom class="robot0:D_Vizual" name="robot0:V_lfknuckle" mesh="robot0:knuckle" />
          <body name="robot0:lfproximal" pos="0 0 0">
            <inertial pos="0 0 0.023" quat="0.707 -0.004 0.004 0.707" mass="0.014" diaginertia="1e-05 1e-05 1e-05" />
            <joint name="robot0:LFJ2" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.571" user="1114" />
            <geom class="robot0:D_Vizual" name="robot0:V_lfproximal" mesh="robot0:F3" />
            <geom class="robot0:DC_Hand" name="robot0:C_lfproximal" type="capsule" pos="0 0 0.0225" size="0.01 0.0225" />
            <body name="robot0:lfmiddle" pos="0 0 0.045">
              <inertial pos="0 0 0.012" quat="0.707 0 0 0.707" mass="0.012" diaginertia="1e-05 1e-05 1e-05" />
              <joint name="robot0:LFJ1" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.571" user="1113" />
              <geom class="robot0:D_Vizual" name="robot0:V_lfmiddle" mesh="robot0:F2" />
              <geom class="robot0:DC_Hand" name="robot0:C_lfmiddle" type="capsule" pos="0 0 0.0125" size="0.00805 0.0125" />
              <body name="robot0:lfdistal" pos="0 0 0.025">
                <inertial pos="0 0 0.015" quat="0.707 -0.003 0.003 0.707" mass="0.01" diaginertia="1e-05 1e-05 1e-05" />
                <joint name="robot0:LFJ0" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.571" user="1112" />
                <geom class="robot0:D_Vizual" name="robot0:V_lfdistal" mesh="robot0:F1" pos="0 0 0.001" />
                <geom class="robot0:DC_Hand" name="robot0:C_lfdistal" type="capsule" pos="0 0 0.012" size="0.00705 0.012" condim="4" />
                <site name="robot0:S_lftip" pos="0 0 0.026" group="3" />
                <site class="robot0:D_Touch" name="robot0:Tch_lftip" />
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="robot0:thbase" pos="0.034 -0.009 0.029" axisangle="0 1 0 0.785">
        <inertial pos="0 0 0" mass="0.01" diaginertia="1e-05 1e-05 1e-05" />
        <joint name="robot0:THJ4" type="hinge" pos="0 0 0" axis="0 0 -1" range="-1.047 1.047" user="1121" />
        <geom name="robot0:V_thbase" type="box" group="1" pos="0 0 0" size="0.001 0.001 0.001" />
        <body name="robot0:thproximal" pos="0 0 0">
          <inertial pos="0 0 0.017" quat="0.982 0 0.001 0.191" mass="0.016" diaginertia="1e-05 1e-05 1e-05" />
          <joint name="robot0:THJ3" type="hinge" pos="0 0 0" axis="1 0 0" range="0 1.222" user="1120" />
          <geom class="robot0:D_Vizual" name="robot0:V_thproximal" mesh="robot0:TH3_z" />
          <geom class="robot0:DC_Hand" name="robot0:C_thproximal" type="capsule" pos="0 0 0.019" size="0.013 0.019" rgba="0.4 0.5 0.6 0.1" />
          <body name="robot0:thhub" pos="0 0 0.038">
            <inertial pos="0 0 0" mass="0.002" diaginertia="1e-05 1e-05 1e-05" />
            <joint name="robot0:THJ2" type="hinge" pos="0 0 0" axis="1 0 0" range="-0.209 0.209" user="1119" />
            <geom name="robot0:V_thhub" type="box" group="1" pos="0 0 0" size="0.001 0.001 0.001" />
            <body name="robot0:thmiddle" pos="0 0 0">
              <inertial pos="0 0 0.016" quat="1 -0.001 -0.007 0.003" mass="0.016" diaginertia="1e-05 1e-05 1e-05" />
              <joint name="robot0:THJ1" type="hinge" pos="0 0 0" axis="0 1 0" range="-0.524 0.524" user="1118" />
              <geom class="robot0:D_Vizual" name="robot0:V_thmiddle" mesh="robot0:TH2_z" />
              <geom class="robot0:DC_Hand" name="robot0:C_thmiddle" type="capsule" pos="0 0 0.016" size="0.011 0.016" />
              <body name="robot0:thdistal" pos="0 0 0.032">
                <inertial pos="0 0 0.016" quat="0.999 -0.005 -0.047 0.005" mass="0.016" diaginertia="1e-05 1e-05 1e-05" />
                <joint name="robot0:THJ0" type="hinge" pos="0 0 0" axis="0 1 0" range="-1.571 0" user="1117" />
                <geom class="robot0:D_Vizual" name="robot0:V_thdistal" mesh="robot0:TH1_z" />
                <geom class="robot0:DC_Hand" name="robot0:C_thdistal" type="capsule" pos="0 0 0.013" size="0.00918 0.013" condim="4" />
                <site name="robot0:S_thtip" pos="0 0 0.0275" group="3" />
                <site class="robot0:D_Touch" name="robot0:Tch_thtip" size="0.005 0.011 0.016" pos="-0.005 0 0.02" />
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
