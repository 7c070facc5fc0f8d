"""Training and detection engines shared by every detector plug-in."""
