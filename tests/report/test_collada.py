"""COLLADA meshes for MuJoCo: triangles, node transforms, units and colours."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cadelac.report.collada import MeshFileError, read_collada
from cadelac.robot.panda import example_robot_data_dir

DAE = """<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="millimeter" meter="0.001"/><up_axis>Z_UP</up_axis></asset>
  <library_effects>
    <effect id="red-fx"><profile_COMMON><technique sid="c"><phong>
      <diffuse><color sid="diffuse">0.8 0.1 0.1 1</color></diffuse>
    </phong></technique></profile_COMMON></effect>
  </library_effects>
  <library_materials>
    <material id="red"><instance_effect url="#red-fx"/></material>
  </library_materials>
  <library_geometries>
    <geometry id="quad"><mesh>
      <source id="quad-pos">
        <float_array id="quad-pos-array" count="15">
          0 0 0  1000 0 0  1000 1000 0  0 1000 0  0 0 1000
        </float_array>
        <technique_common>
          <accessor source="#quad-pos-array" count="5" stride="3"/>
        </technique_common>
      </source>
      <source id="quad-n">
        <float_array id="quad-n-array" count="3">0 0 1</float_array>
        <technique_common><accessor source="#quad-n-array" count="1" stride="3"/></technique_common>
      </source>
      <vertices id="quad-v"><input semantic="POSITION" source="#quad-pos"/></vertices>
      <polylist material="sym" count="1">
        <input semantic="VERTEX" source="#quad-v" offset="0"/>
        <input semantic="NORMAL" source="#quad-n" offset="1"/>
        <vcount>4</vcount>
        <p>0 0 1 0 2 0 3 0</p>
      </polylist>
      <triangles count="1">
        <input semantic="VERTEX" source="#quad-v" offset="0"/>
        <p>0 1 4</p>
      </triangles>
    </mesh></geometry>
  </library_geometries>
  <library_visual_scenes><visual_scene id="s">
    <node id="n"><matrix>1 0 0 0 0 1 0 0 0 0 1 2000 0 0 0 1</matrix>
      <instance_geometry url="#quad"><bind_material><technique_common>
        <instance_material symbol="sym" target="#red"/>
      </technique_common></bind_material></instance_geometry>
    </node>
  </visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#s"/></scene>
</COLLADA>
"""


def test_polygons_become_triangles_placed_scaled_and_coloured(tmp_path: Path) -> None:
    f = tmp_path / "quad.dae"
    f.write_text(DAE)
    parts = {p.rgba: p for p in read_collada(f)}
    red, plain = parts[(0.8, 0.1, 0.1, 1.0)], parts[(0.9, 0.9, 0.9, 1.0)]
    # The quad is a fan of two triangles; millimetres became metres; the node lifted it 2 m.
    assert red.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    np.testing.assert_allclose(red.vertices[[0, 2]], [[0, 0, 2], [1, 1, 2]], atol=1e-6)
    # The unbound primitive keeps the default grey and its own triangle.
    assert plain.faces.shape == (1, 3)
    np.testing.assert_allclose(plain.vertices[plain.faces[0, 2]], [0, 0, 3], atol=1e-6)


def test_bad_files_are_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(MeshFileError, match="cannot read"):
        read_collada(tmp_path / "missing.dae")
    (tmp_path / "bad.dae").write_text(DAE.replace("<p>0 1 4</p>", "<p>0 1 9</p>"))
    with pytest.raises(MeshFileError, match="beyond the vertex list"):
        read_collada(tmp_path / "bad.dae")


def test_the_pandas_visual_meshes_read() -> None:
    mesh = example_robot_data_dir() / "panda_description" / "meshes" / "visual" / "link1.dae"
    (part,) = read_collada(mesh)
    assert part.faces.shape[0] > 1000
    # Link 1 is about 11 cm wide and 25 cm tall: metres, not millimetres.
    size = part.vertices.max(axis=0) - part.vertices.min(axis=0)
    assert 0.08 < size[0] < 0.15 and 0.2 < size[2] < 0.3
