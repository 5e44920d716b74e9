"""The organizational level: the FSM description file and its interpreter (paper Sections 4 and 5.1)."""
