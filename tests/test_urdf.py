"""URDFs as they are found in the wild (issue 8): ROS elements atp ignores, package:// and relative mesh
paths, fixed joints in the chain, a `world` link, fingers and mimic joints off the chain; and errors that
name the problem (an unknown tip with candidates, missing limits, a file that does not parse)."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from atp.constants import FK_AGREEMENT_TOL_M
from atp.errors import InvalidArgumentError
from atp.robot.kinematics import get_robot, resolve_robot, robot_from_urdf
from atp.robot.urdf import UrdfError, copy_robot_files, default_tip, read_urdf, resolve_mesh

MESH_OBJ = "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n"


def wild_urdf(root, joint4: str = 'type="revolute"', limit4: str = '<limit lower="-2" upper="2" velocity="1.5" effort="10"/>',
              fingers: bool = True) -> str:
    """A 4-joint arm as exported by ROS tools: world link, fixed base joint with an offset, <transmission>,
    <gazebo>, <ros2_control>, package:// and relative meshes, a fixed flange, two fingers (one mimic)."""
    (root / "my_robot_description" / "meshes").mkdir(parents=True, exist_ok=True)
    (root / "my_robot_description" / "meshes" / "link1.obj").write_text("mtllib link1.mtl\n" + MESH_OBJ)
    (root / "my_robot_description" / "meshes" / "link1.mtl").write_text("newmtl a\nKd 1 0 0\n")
    (root / "my_robot_description" / "urdf").mkdir(parents=True, exist_ok=True)
    (root / "my_robot_description" / "urdf" / "local.obj").write_text(MESH_OBJ)

    def link(name, geom='<cylinder radius="0.04" length="0.2"/>'):
        return (f'<link name="{name}"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" '
                f'iyz="0" izz="0.01"/></inertial><visual><origin xyz="0 0 0.1"/><geometry>{geom}</geometry></visual>'
                f'<collision><origin xyz="0 0 0.1"/><geometry>{geom}</geometry></collision></link>')

    def joint(name, parent, child, xyz, axis="0 0 1", kind='type="revolute"',
              limit='<limit lower="-2.5" upper="2.5" velocity="2.0" effort="50"/>', rpy="0 0 0", more=""):
        return (f'<joint name="{name}" {kind}><parent link="{parent}"/><child link="{child}"/>'
                f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>{limit}{more}</joint>')

    hand = f"""
  {joint("finger_left_joint", "flange", "finger_left", "0 0.02 0.03", axis="0 1 0", kind='type="prismatic"',
         limit='<limit lower="0" upper="0.04" velocity="0.2" effort="20"/>')}
  {link("finger_left")}
  {joint("finger_right_joint", "flange", "finger_right", "0 -0.02 0.03", axis="0 -1 0", kind='type="prismatic"',
         limit='<limit lower="0" upper="0.04" velocity="0.2" effort="20"/>', more='<mimic joint="finger_left_joint"/>')}
  {link("finger_right")}""" if fingers else ""
    return f"""<?xml version="1.0"?>
<robot name="wild_arm" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <link name="world"/>
  {joint("world_to_base", "world", "base_link", "0.1 0.2 0.05", kind='type="fixed"', limit="", rpy="0 0 0.3")}
  {link("base_link", '<mesh filename="package://my_robot_description/meshes/link1.obj" scale="1 1 1"/>')}
  {joint("j1", "base_link", "l1", "0 0 0.1")}
  {link("l1", '<mesh filename="local.obj"/>')}
  {joint("j2", "l1", "l2", "0 0 0.2", axis="0 1 0", rpy="0.1 0 0")}
  {link("l2")}
  {joint("j3", "l2", "l3", "0 0 0.3", axis="0 1 0")}
  {link("l3", '<box size="0.05 0.05 0.2"/>')}
  {joint("j4", "l3", "l4", "0 0 0.25", axis="0 0 1", kind=joint4, limit=limit4)}
  {link("l4", '<sphere radius="0.04"/>')}
  {joint("flange_joint", "l4", "flange", "0 0 0.08", kind='type="fixed"', limit="")}
  <link name="flange"/>{hand}
  <transmission name="j1_trans"><type>transmission_interface/SimpleTransmission</type>
    <joint name="j1"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface></joint>
    <actuator name="j1_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <gazebo><plugin filename="libgazebo_ros2_control.so" name="gazebo_ros2_control"><parameters>x.yaml</parameters></plugin></gazebo>
  <gazebo reference="l1"><material>Gazebo/Orange</material></gazebo>
  <ros2_control name="wild" type="system"><hardware><plugin>mock_components/GenericSystem</plugin></hardware>
    <joint name="j1"><command_interface name="position"/><state_interface name="position"/></joint></ros2_control>
</robot>
"""


@pytest.fixture
def wild(tmp_path):
    path = tmp_path / "my_robot_description" / "urdf" / "wild_arm.urdf"
    text = wild_urdf(tmp_path)
    path.write_text(text)
    return path


def test_wild_urdf_loads_the_chain_to_the_tip_and_ignores_the_rest(wild):
    robot = robot_from_urdf(wild, "flange")
    assert robot.name == "wild_arm" and robot.base_link == "world"
    assert robot.joint_names == ("j1", "j2", "j3", "j4")                 # fixed and finger joints left out
    np.testing.assert_allclose(robot.lower, [-2.5, -2.5, -2.5, -2])
    np.testing.assert_allclose(robot.velocity_limits, [2.0, 2.0, 2.0, 1.5])
    desc = read_urdf(wild)
    meshes = {g.filename: g.mesh_path for g in desc.mesh_geometries()}
    assert meshes["package://my_robot_description/meshes/link1.obj"].name == "link1.obj"
    assert meshes["local.obj"] == wild.parent / "local.obj"


def test_wild_urdf_kinematics_match_pybullet(wild, rng):
    robot = robot_from_urdf(wild, "flange")
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(wild), useFixedBase=True, physicsClientId=cid)
        idx = {p.getJointInfo(body, j, physicsClientId=cid)[1].decode(): j for j in range(p.getNumJoints(body, physicsClientId=cid))}
        ee = idx["flange_joint"]
        for q in rng.uniform(robot.lower, robot.upper, size=(10, robot.dof)):
            for n, v in zip(robot.joint_names, q):
                p.resetJointState(body, idx[n], float(v), physicsClientId=cid)
            st = p.getLinkState(body, ee, computeForwardKinematics=True, physicsClientId=cid)
            np.testing.assert_allclose(robot.fk(q), st[4], atol=FK_AGREEMENT_TOL_M)
    finally:
        p.disconnect(cid)


def test_default_tip_is_the_one_obvious_leaf_or_a_listed_choice(wild, tmp_path):
    # Two fingers are leaves with the most joints on their path: no single obvious tip.
    with pytest.raises(UrdfError, match=r"no single obvious tip.*finger_left.*finger_right"):
        default_tip(read_urdf(wild))
    assert get_robot("lwr4").ee_link == default_tip(read_urdf(get_robot("lwr4").urdf_path))
    bare = tmp_path / "my_robot_description" / "urdf" / "bare.urdf"
    bare.write_text(wild_urdf(tmp_path, fingers=False))
    assert robot_from_urdf(bare).ee_link == "flange"


def test_unknown_tip_lists_candidates(wild):
    with pytest.raises(UrdfError, match=r"link 'flang' is not in the URDF; did you mean \['flange'\].*leaf links") as e:
        robot_from_urdf(wild, "flang")
    assert e.value.field == "ee_link"


def test_continuous_joint_needs_limits_unless_overridden(wild, tmp_path):
    path = tmp_path / "cont.urdf"
    path.write_text(wild_urdf(tmp_path, joint4='type="continuous"', limit4='<limit velocity="3" effort="10"/>'))
    with pytest.raises(UrdfError, match=r"no position limits for \['j4 \(continuous, line \d+\)'\].*--joint-limit"):
        robot_from_urdf(path, "flange")
    robot = robot_from_urdf(path, "flange", joint_limits={"j4": (-3.0, 3.0)})
    assert robot.upper[3] == 3.0 and robot.velocity_limits[3] == 3.0
    path.write_text(wild_urdf(tmp_path, limit4=""))
    with pytest.raises(UrdfError, match=r"no position limits for \['j4.*no positive velocity limit for \['j4"):
        robot_from_urdf(path, "flange")
    with pytest.raises(UrdfError, match=r"not joints of the chain"):
        robot_from_urdf(path, "flange", joint_limits={"nope": (0, 1)})


def test_prismatic_or_mimic_joint_on_the_chain_is_refused(wild):
    with pytest.raises(UrdfError, match=r"'finger_left_joint' on the chain to 'finger_left' is prismatic"):
        robot_from_urdf(wild, "finger_left")


def test_malformed_urdf_names_the_line(tmp_path):
    path = tmp_path / "broken.urdf"
    path.write_text('<?xml version="1.0"?>\n<robot name="x">\n  <link name="a">\n  </lnk>\n</robot>\n')
    with pytest.raises(UrdfError, match=r"broken.urdf: not well-formed XML: mismatched tag: line 4"):
        read_urdf(path)
    path.write_text('<robot name="x"><link name="a"/><joint name="j" type="revolute"><parent link="a"/>'
                    '<child link="missing"/></joint></robot>')
    with pytest.raises(UrdfError, match=r"joint 'j' \(line 1\) names child link 'missing'"):
        read_urdf(path)
    path.write_text('<sdf/>')
    with pytest.raises(UrdfError, match=r"root element is <sdf>"):
        read_urdf(path)
    with pytest.raises(UrdfError, match=r"no such URDF"):
        read_urdf(tmp_path / "nope.urdf")


def test_resolve_robot_refuses_what_is_neither_name_nor_urdf():
    with pytest.raises(InvalidArgumentError, match=r"unknown robot 'ur5'.*built-in name"):
        resolve_robot("ur5")


def test_self_contained_copy_rewrites_mesh_paths(wild, tmp_path):
    files = copy_robot_files(read_urdf(wild), tmp_path / "copy", urdf_name="wild_arm.urdf")
    assert list(files)[0] == "wild_arm.urdf"
    assert {"meshes/meshes/link1.obj", "meshes/meshes/link1.mtl", "meshes/urdf/local.obj"} <= set(files)
    copy = read_urdf(tmp_path / "copy" / "wild_arm.urdf")
    for g in copy.mesh_geometries():
        assert g.filename.startswith("meshes/") and g.mesh_path.is_relative_to(tmp_path / "copy")
    # The copy's kinematics are the original's.
    q = np.array([0.3, -0.4, 0.5, 1.0])
    np.testing.assert_allclose(robot_from_urdf(tmp_path / "copy" / "wild_arm.urdf", "flange").fk(q),
                               robot_from_urdf(wild, "flange").fk(q), atol=1e-15)


def test_missing_mesh_is_named_unless_allowed(wild, tmp_path):
    (wild.parent / "local.obj").unlink()
    with pytest.raises(UrdfError, match=r"meshes not found .*local.obj"):
        copy_robot_files(read_urdf(wild), tmp_path / "copy")
    files = copy_robot_files(read_urdf(wild), tmp_path / "copy2", allow_missing_meshes=True)
    assert "meshes/link1.obj" in files
    assert 'filename="local.obj"' in (tmp_path / "copy2" / "robot.urdf").read_text()      # left as it was


def test_package_paths_resolve_like_ros_and_pybullet(tmp_path):
    pkg = tmp_path / "ws" / "src" / "arm_description"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "urdf").mkdir()
    (pkg / "meshes" / "a.stl").write_bytes(b"solid")
    assert resolve_mesh("package://arm_description/meshes/a.stl", pkg / "urdf") == pkg / "meshes" / "a.stl"
    assert resolve_mesh("file://" + str(pkg / "meshes" / "a.stl"), tmp_path) == pkg / "meshes" / "a.stl"
    assert resolve_mesh("package://other_pkg/meshes/a.stl", pkg / "urdf") is None
