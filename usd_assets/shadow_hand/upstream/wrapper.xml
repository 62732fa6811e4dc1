<!-- bimanwarp wrapper around the unmodified gymnasium-robotics Shadow Hand (see LICENSE.md). -->
<mujoco model="shadow_hand_upstream">
    <compiler angle="radian" coordinate="local" meshdir="stls/hand"/>
    <option timestep="0.002"/>
    <include file="hand/shared.xml"/>
    <asset>
        <include file="hand/shared_asset.xml"/>
    </asset>
    <worldbody>
        <include file="hand/robot.xml"/>
    </worldbody>
</mujoco>
