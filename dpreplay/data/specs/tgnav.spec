# Standard TOGSNAV string, manual section 4.3.2:
# TGNAV,hhh.hh,+ppp.pp,+rrr.rr,cc,m,,dddd.ddd,,+x.xx,+y.yy,qqq.qq,www.ww,eee.ee,aaa.aa
$TGNAV,%hea:f06.2%,%pit:f+07.2%,%rol:f+07.2%,%erf%,%mod%,,%dep:f08.3%,,%bvx:/1000:f+05.2%,%bvy:/1000:f+05.2%,%br1:/100:f06.2%,%br2:/100:f06.2%,%br3:/100:f06.2%,%br4:/100:f06.2%
