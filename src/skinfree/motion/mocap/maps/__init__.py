"""Built-in joint maps (source joint -> anny bone), one YAML file each; chosen by the joint names found."""
