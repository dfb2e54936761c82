"""The arm: its parameters (`spec`), their SDFormat (`sdf`) and their Drake plants (`plant`)."""
