"""envs/ant"""
