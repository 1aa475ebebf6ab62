pub mod wand_rig;
