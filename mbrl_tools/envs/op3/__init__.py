"""envs/op3"""
