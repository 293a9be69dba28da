//! Output writers: VTK XML for ParaView.

pub mod vtk;
